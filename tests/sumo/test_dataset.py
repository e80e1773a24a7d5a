"""Dataset-level behaviour: layout and manifest, determinism, resume, atomic shards."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from drope_traj.sumo import generator
from drope_traj.sumo.generator import generate_dataset, make_shard, plan_shards
from drope_traj.womd.convert import load_scenarios

pytestmark = pytest.mark.sumo


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.glob("*/*.tfrecord")) + [root / "manifest.json"]
    }


def test_layout_and_manifest(tiny_dataset: Path) -> None:
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    assert manifest["complete"] and manifest["num_scenes"] == 6
    counts = {name: split["num_scenes"] for name, split in manifest["splits"].items()}
    assert counts == {"train": 4, "val": 1, "test": 1}
    for name, split in manifest["splits"].items():
        for k, shard in enumerate(split["shards"]):
            assert shard["file"] == f"{name}/{name}-{k:05d}.tfrecord"
            assert shard["status"] == "done"
            assert len(list(load_scenarios(tiny_dataset / shard["file"]))) == shard["num_scenes"]
    assert not list(tiny_dataset.rglob("*.tmp"))


def test_splits_use_disjoint_seeds_and_networks(tiny_dataset: Path) -> None:
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    seeds = {
        name: {s["sumo_seed"] for s in split["shards"]}
        for name, split in manifest["splits"].items()
    }
    all_seeds = [s for split in manifest["splits"].values() for s in split["shards"]]
    assert len({s["sumo_seed"] for s in all_seeds}) == len(all_seeds)
    assert not (seeds["train"] & seeds["val"]) and not (seeds["train"] & seeds["test"])
    ids = [s.scenario_id for s in load_scenarios(sorted(tiny_dataset.glob("*/*.tfrecord")))]
    assert len(set(ids)) == len(ids)


def test_same_seed_gives_byte_identical_files(tiny_dataset: Path, tiny_dataset_again: Path) -> None:
    assert _files(tiny_dataset) == _files(tiny_dataset_again)


def test_other_seed_gives_other_seeds(tiny_config_factory, tmp_path: Path) -> None:
    ours = [
        s.seed_sequence(0).generate_state(1)[0] for s in plan_shards(tiny_config_factory(tmp_path))
    ]
    theirs = [
        s.seed_sequence(0).generate_state(1)[0]
        for s in plan_shards(tiny_config_factory(tmp_path, ["seed=8"]))
    ]
    assert not set(ours) & set(theirs)


def test_resume_skips_finished_shards(
    tiny_dataset: Path, tiny_config_factory, tmp_path: Path
) -> None:
    out = tmp_path / "resumed"
    shutil.copytree(tiny_dataset, out)
    victim = out / "val" / "val-00000.tfrecord"
    victim.unlink()
    (out / "val" / ".val-00000.tfrecord.junk.tmp").write_bytes(b"partial")  # a killed writer
    before = {p: p.stat().st_mtime_ns for p in out.glob("*/*.tfrecord")}
    summary = generate_dataset(tiny_config_factory(out), progress=False)
    assert summary.skipped_shards == len(plan_shards(tiny_config_factory(out))) - 1
    assert summary.made_scenes == 1
    for p, mtime in before.items():
        assert p.stat().st_mtime_ns == mtime, p
    assert victim.read_bytes() == (tiny_dataset / "val" / "val-00000.tfrecord").read_bytes()
    assert json.loads((out / "manifest.json").read_text())["complete"]
    assert not list(out.rglob("*.tmp"))


def test_resume_refuses_other_config(
    tiny_dataset: Path, tiny_config_factory, tmp_path: Path
) -> None:
    out = tmp_path / "other"
    shutil.copytree(tiny_dataset, out)
    with pytest.raises(ValueError, match="different config"):
        generate_dataset(tiny_config_factory(out, ["seed=99"]), progress=False)


def test_failed_shard_leaves_no_file(
    tiny_config_factory, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = tiny_config_factory(
        tmp_path,
        [
            "num_scenes=2",
            "splits.train.fraction=1",
            "splits.val.fraction=0",
            "splits.test.fraction=0",
        ],
    )
    spec = plan_shards(cfg)[0]
    real = generator.arrays_to_scenario
    calls = []

    def failing(arrays):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("interrupted mid-shard")
        return real(arrays)

    monkeypatch.setattr(generator, "arrays_to_scenario", failing)
    with pytest.raises(RuntimeError, match="interrupted"):
        make_shard(spec, cfg, tmp_path / spec.relpath)
    assert not (tmp_path / spec.relpath).exists()
    assert not list(tmp_path.rglob("*.tfrecord*"))


def test_scene_density_is_reported(tiny_dataset: Path) -> None:
    scenes = list(load_scenarios(sorted(tiny_dataset.glob("*/*.tfrecord"))))
    near = [
        int(
            (
                np.hypot(
                    s.x[:, s.current_index] - s.x[s.sdc_index, s.current_index],
                    s.y[:, s.current_index] - s.y[s.sdc_index, s.current_index],
                )
                <= 100
            )[s.valid[:, s.current_index]].sum()
        )
        for s in scenes
    ]
    assert np.median(near) >= 25  # the tiny nets are small; the default config gives >= 40
