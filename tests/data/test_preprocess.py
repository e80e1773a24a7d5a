"""Shard writing: manifest, idempotent re-runs, resume, skipped records, corrupt shards, the app."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from drope_traj.apps.preprocess import run
from drope_traj.core.paths import CONF_DIR
from drope_traj.data.dataset import SceneStream
from drope_traj.data.shards import ShardError, read_manifest, read_shard
from drope_traj.data.writing import preprocess
from tests.factories import make_scenario, raw_inputs, small_config, small_space, write_tfrecord


def _raw(tmp_path: Path, files: int = 2, per_file: int = 5) -> Path:
    return raw_inputs(tmp_path, files, per_file)


def test_manifest_and_provenance(tmp_path: Path) -> None:
    raw = _raw(tmp_path)
    out = tmp_path / "out"
    manifest = preprocess(
        str(raw / "*.tfrecord"),
        out,
        small_space(),
        small_config(),
        scenes_per_shard=2,
        num_workers=2,
    )
    assert (
        manifest["num_scenes"] == 10
        and manifest["num_shards"] == 6
        and manifest["num_skipped"] == 0
    )
    assert [s["scenes"] for s in manifest["shards"]] == [2, 2, 1, 2, 2, 1]
    assert read_manifest(str(out)) == manifest
    scenes = list(read_shard(str(out / "in-1.tfrecord-00001.tar")))
    assert [str(s["scenario_id"]) for s in scenes] == ["s1_2", "s1_3"]
    assert [int(s["record_index"]) for s in scenes] == [2, 3]
    assert str(scenes[0]["source"]) == str((raw / "in-1.tfrecord").resolve())


def test_rerun_is_idempotent_and_resumes(tmp_path: Path) -> None:
    raw = _raw(tmp_path, files=1)
    out = tmp_path / "out"
    first = preprocess(
        str(raw / "*.tfrecord"), out, small_space(), small_config(), scenes_per_shard=2
    )
    stamps = {p.name: p.stat().st_mtime_ns for p in out.glob("*.tar")}
    again = preprocess(
        str(raw / "*.tfrecord"), out, small_space(), small_config(), scenes_per_shard=2
    )
    assert again["shards"] == first["shards"]
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.tar")} == stamps  # nothing rewritten
    # An interrupted run: one shard never finished (no marker) -> only it is redone.
    (out / "in-0.tfrecord-00001.json").unlink()
    (out / "in-0.tfrecord-00001.tar").unlink()
    resumed = preprocess(
        str(raw / "*.tfrecord"), out, small_space(), small_config(), scenes_per_shard=2
    )
    assert resumed["shards"] == first["shards"]
    assert (out / "in-0.tfrecord-00000.tar").stat().st_mtime_ns == stamps["in-0.tfrecord-00000.tar"]
    # Another config into the same folder is refused unless overwrite.
    with pytest.raises(RuntimeError, match="config hash"):
        preprocess(
            str(raw / "*.tfrecord"),
            out,
            small_space(),
            small_config(max_agents=3),
            scenes_per_shard=2,
        )
    redone = preprocess(
        str(raw / "*.tfrecord"),
        out,
        small_space(),
        small_config(max_agents=3),
        scenes_per_shard=2,
        overwrite=True,
    )
    assert redone["config_hash"] != first["config_hash"] and redone["num_scenes"] == 5


def test_job_split_covers_every_file_once(tmp_path: Path) -> None:
    raw = _raw(tmp_path, files=3, per_file=1)
    out = tmp_path / "out"
    names = []
    for job in range(2):
        m = preprocess(
            str(raw / "*.tfrecord"), out, small_space(), small_config(), num_jobs=2, job_index=job
        )
        names.append({s["name"] for s in m["shards"]})
    assert names[0] < names[1] and len(names[1]) == 3  # job 1's manifest sees job 0's shards too


def test_bad_records_are_skipped_with_reasons(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    good = make_scenario(0, scenario_id="good")
    bad = make_scenario(1, scenario_id="bad")
    bad.valid[0, 10] = False  # sdc invalid at the current step
    path = write_tfrecord(raw / "mixed.tfrecord", [good, bad, good])
    data = bytearray(path.read_bytes())
    data[-10] ^= 0xFF  # damage the last record's payload
    path.write_bytes(bytes(data))
    manifest = preprocess(str(path), tmp_path / "out", small_space(), small_config())
    assert manifest["num_scenes"] == 1 and manifest["num_skipped"] == 2
    reasons = " | ".join(s["reason"] for s in manifest["skipped"])
    assert "sdc" in reasons and "mixed.tfrecord" in reasons


def test_corrupt_shard_names_the_file(tmp_path: Path, shard_dir: Path) -> None:
    root = tmp_path / "copy"
    shutil.copytree(shard_dir, root)
    victim = root / read_manifest(str(root))["shards"][1]["name"]
    data = bytearray(victim.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 600] = b"\x00garbage" * 75
    victim.write_bytes(bytes(data))
    with pytest.raises(ShardError, match=victim.name):
        list(read_shard(str(victim)))
    with pytest.raises(ShardError, match=victim.name):
        for _ in SceneStream(str(root), batch_size=2):
            pass
    victim.write_bytes(victim.read_bytes()[:1024])  # truncated
    with pytest.raises(ShardError, match=victim.name):
        for _ in SceneStream(str(root), batch_size=2):
            pass
    (root / "manifest.json").unlink()
    with pytest.raises(ShardError, match="manifest"):
        SceneStream(str(root), batch_size=2)


def test_npy_members_load_without_pickle(shard_dir: Path) -> None:
    import io
    import tarfile

    name = read_manifest(str(shard_dir))["shards"][0]["name"]
    with tarfile.open(shard_dir / name) as tar:
        members = tar.getmembers()
        assert all(m.name.endswith((".npy", ".log.npz", ".sums.json")) for m in members)
        arr = np.load(io.BytesIO(tar.extractfile(members[0]).read()), allow_pickle=False)
        assert arr.dtype != object
        npz = next(m for m in members if m.name.endswith(".log.npz"))
        with np.load(io.BytesIO(tar.extractfile(npz).read()), allow_pickle=False) as log:
            assert all(log[k].dtype != object for k in log.files)


def test_hydra_app(tmp_path: Path) -> None:
    raw = _raw(tmp_path, files=1, per_file=2)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(
            "preprocess",
            overrides=[
                f"input={raw}/*.tfrecord",
                f"output_dir={tmp_path / 'out'}",
                "scene.max_map_tokens=32",
                "scene.points_per_token=5",
            ],
        )
    manifest = run(cfg)
    assert manifest["num_scenes"] == 2
    assert (
        json.loads((tmp_path / "out" / "manifest.json").read_text())["config"]["scene"][
            "max_map_tokens"
        ]
        == 32
    )
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(
            "preprocess",
            overrides=[
                f"input={raw}/*.tfrecord",
                f"output_dir={tmp_path / 'out'}",
                "scene.max_map_tokens=32",
                "scene.points_per_token=5",
                "stage=manifest",
            ],
        )
    assert run(cfg)["shards"] == manifest["shards"]
