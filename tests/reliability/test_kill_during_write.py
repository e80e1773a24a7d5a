"""Issue 15 item 9: SIGKILL inside a write, for generate, preprocess and checkpoint saving.

Each trial runs the real writer in a forked child (``tests.reliability.kill``) that kills itself
after a random number of written bytes (fixed seed), with the partial data of that write on
disk. After the kill the folder may hold only complete files under final names (each equal to
the one an uninterrupted run writes; temporaries are hidden ``.*.tmp`` names); a second kill
hits the resume; then a last run resumes to the end and the folder must be the uninterrupted
run's, file for file (sha256; markers and manifests without their timings), with no temporary
left. Generation fakes only the SUMO run and the scene cutting (``simulate`` / ``iter_scenes``)
and runs its shards inline instead of in a process pool; the manifest and the shard files go
through the real writers (``generate_dataset``, ``make_shard``, ``TFRecordWriter``).
Checkpoints go through the project's ``StepCheckpoints`` callback, i.e. ``trainer.save_checkpoint``
with the trainer config's ``AtomicCheckpointIO``, and the JSON record next to it.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import random
import shutil
import tempfile
import zlib
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from omegaconf import OmegaConf

from drope_traj.core.paths import CONF_DIR
from drope_traj.data.writing import preprocess
from drope_traj.model.callbacks import StepCheckpoints
from drope_traj.model.checkpoint_io import AtomicCheckpointIO
from drope_traj.sumo import generator
from drope_traj.sumo.config import build_config
from drope_traj.sumo.generator import generate_dataset
from tests.factories import make_scenario, small_config, small_space, write_tfrecord
from tests.reliability.kill import run_killed
from tests.tiny_run import tiny_train

#: Every trial forks a child and kills it inside a write: the module runs minutes, hence slow.
pytestmark = pytest.mark.slow

TRIALS = 20
_TIMINGS = ("seconds", "process_seconds", "train_wall_s", "train_cpu_s")


def _digest(path: Path) -> str:
    data = path.read_bytes()
    if path.suffix == ".json":
        obj = json.loads(data)
        for key in _TIMINGS:
            obj.pop(key, None)
        data = json.dumps(obj, sort_keys=True).encode()
    return hashlib.sha256(data).hexdigest()


def _tree(root: Path) -> dict[str, str]:
    """Every file under ``root`` (temporaries included) -> sha256."""
    return {str(p.relative_to(root)): _digest(p) for p in sorted(root.rglob("*")) if p.is_file()}


def _final(root: Path) -> dict[str, str]:
    """Files under final names (not hidden temporaries) -> sha256."""
    return {k: v for k, v in _tree(root).items() if not Path(k).name.startswith(".")}


def _kill_point(sizes: list[int], rng: random.Random, by_write: bool) -> int:
    """A byte count to kill at: uniform over the bytes, or (``by_write``) a random write, so that
    the small files (markers, records) are hit as often as the big ones, and a random byte in it."""
    if not by_write:
        return rng.randint(1, max(sum(sizes), 1))
    i = rng.randrange(len(sizes))
    return sum(sizes[:i]) + rng.randint(1, max(sizes[i], 1))


def _trials(
    tmp_path: Path,
    run,
    reference: dict[str, str],
    sizes: list[int],
    check_visible,
    litter: str | None = None,
) -> None:
    """``TRIALS`` kill-resume-kill-finish cycles, each against ``reference`` (the straight run).

    Args:
        sizes: the size of every write of the straight run, in order.
        litter: a glob of hidden temporaries a finished run may leave (of a write killed
            earlier); any other temporary left is a failure.
    """
    rng, total = random.Random(15), sum(sizes)
    for trial in range(TRIALS):
        out = tmp_path / f"trial{trial}"
        first = _kill_point(sizes, rng, by_write=trial % 2 == 1)
        status, _ = run_killed(functools.partial(run, out), first)
        # timings in the JSON files make a run's byte count vary by a few bytes
        assert status == "killed" or first > total - 256, (trial, first, total)
        check_visible(out, reference)
        # a kill during the resume (it may finish first)
        run_killed(functools.partial(run, out), _kill_point(sizes, rng, by_write=trial % 2 == 0))
        check_visible(out, reference)
        run(out)
        assert _final(out) == reference, (
            f"trial {trial} (killed after {first} bytes) differs from the straight run"
        )
        allowed = {str(p.relative_to(out)) for p in out.glob(litter)} if litter else set()
        left = set(_tree(out)) - set(reference) - allowed
        assert not left, f"trial {trial}: temporaries left after the finished run: {sorted(left)}"
        shutil.rmtree(out)


def _same_or_absent(out: Path, reference: dict[str, str]) -> None:
    for name, digest in _final(out).items():
        assert reference.get(name) == digest, f"{name} is visible and is not the finished file"


# -- preprocess ----------------------------------------------------------------------------------


def test_preprocess_killed_inside_writes_resumes_to_the_straight_run(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    for f in range(2):
        write_tfrecord(
            raw / f"in-{f}.tfrecord",
            [make_scenario(f * 10 + i, scenario_id=f"s{f}_{i}") for i in range(3)],
        )

    def run(out: Path) -> None:
        preprocess(str(raw / "*.tfrecord"), out, small_space(), small_config(), scenes_per_shard=2)

    straight = tmp_path / "straight"
    status, sizes = run_killed(lambda: run(straight), None)
    assert status == "done" and sizes
    reference = _final(straight)
    assert reference == _tree(straight)  # a straight run leaves no temporary
    assert len([k for k in reference if k.endswith(".tar")]) == 4 and "manifest.json" in reference
    # a manifest write killed half-way leaves its hidden temporary: build_manifest cannot tell it
    # from the temporary of a concurrent fan-out job, so it stays (litter, never under a final name)
    _trials(tmp_path, run, reference, sizes, _same_or_absent, litter=".manifest.json.*.tmp")


# -- generate ------------------------------------------------------------------------------------


class _InlineExecutor:
    """``ProcessPoolExecutor`` stand-in: runs each task at submit (one process to kill)."""

    def __init__(self, *args, **kwargs) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass

    def submit(self, fn, *args):
        from concurrent.futures import Future

        fut: Future = Future()
        fut.set_result(fn(*args))
        return fut


def _fake_simulate(spec, cfg, attempt, workdir):
    net = SimpleNamespace(family="grid", car_lane_km=1.0, num_junctions=4, num_signals=1)
    return SimpleNamespace(
        sumo_seed=spec.index,
        network=net,
        demand=SimpleNamespace(sigma=0.5, car_density=20.0),
        fcd=None,
        signals=None,
        road=None,
        parked=SimpleNamespace(kind=[]),
        rng=None,
    )


def _fake_scenes(fcd, signals, road, parked, cfg, rng, key, stats):
    for i in range(64):
        stats.windows += 1
        yield make_scenario(zlib.crc32(f"{key}/{i}".encode()) % 100_000, scenario_id=f"{key}/{i}")


def test_generate_killed_inside_writes_resumes_to_the_straight_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(generator, "check_sumo", lambda: None)
    monkeypatch.setattr(generator, "simulate", _fake_simulate)
    monkeypatch.setattr(generator, "iter_scenes", _fake_scenes)
    monkeypatch.setattr(generator, "ProcessPoolExecutor", _InlineExecutor)
    node = OmegaConf.merge(
        OmegaConf.load(CONF_DIR / "generate.yaml"),
        OmegaConf.from_dotlist(["num_scenes=12", "scenes_per_shard=2", "workers=1"]),
    )
    base = build_config(node)

    def run(out: Path) -> None:
        generate_dataset(dataclasses.replace(base, output_dir=str(out)), progress=False)

    straight = tmp_path / "straight"
    status, sizes = run_killed(lambda: run(straight), None)
    assert status == "done" and sizes
    reference = _final(straight)
    assert reference == _tree(straight)  # a straight run leaves no temporary
    assert len([k for k in reference if k.endswith(".tfrecord")]) >= 6

    def check_visible(out: Path, ref: dict[str, str]) -> None:
        final = _final(out)
        manifest = final.pop("manifest.json", None)
        for name, digest in final.items():
            assert ref.get(name) == digest, f"{name} is visible and is not the finished shard"
        if (
            manifest is not None
        ):  # rewritten after every shard: what it calls done must be there, finished
            doc = json.loads((out / "manifest.json").read_text())
            for split in doc["splits"].values():
                for shard in split["shards"]:
                    if shard["status"] == "done":
                        assert final.get(shard["file"]) == ref[shard["file"]], shard["file"]

    _trials(tmp_path, run, reference, sizes, check_visible)


# -- checkpoints ---------------------------------------------------------------------------------


def test_checkpoint_saving_killed_inside_writes(
    compose_cfg, tiny_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import hydra

    scratch = tmp_path / "system-tmp"  # fsspec's transaction writes to a mkstemp file: keep it here
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))

    overrides = [o for o in tiny_train(tiny_root) if "callbacks.ckpt" not in o]
    cfg = compose_cfg("train", [*overrides, "trainer.max_steps=1"])
    torch.manual_seed(0)
    trainer = hydra.utils.instantiate(
        cfg.trainer, callbacks=[], logger=False, enable_checkpointing=False
    )
    assert isinstance(
        trainer.strategy.checkpoint_io, AtomicCheckpointIO
    )  # conf/trainer/default.yaml
    trainer.fit(hydra.utils.instantiate(cfg.model), datamodule=hydra.utils.instantiate(cfg.data))

    def run(out: Path) -> None:
        StepCheckpoints(str(out), steps=[1])._save(trainer)

    straight = tmp_path / "straight"
    status, sizes = run_killed(lambda: run(straight), None)
    assert status == "done" and sizes
    reference = _final(straight)
    assert reference == _tree(straight)  # a straight run leaves no temporary
    assert sorted(reference) == ["step_000001.ckpt", "step_000001.json"], sorted(reference)
    weights = torch.load(straight / "step_000001.ckpt", weights_only=True)["state_dict"]

    def check_visible(out: Path, ref: dict[str, str]) -> None:
        _same_or_absent(out, ref)
        if (out / "step_000001.ckpt").exists():
            state = torch.load(out / "step_000001.ckpt", weights_only=True)["state_dict"]
            assert state.keys() == weights.keys()
            assert all(torch.equal(state[k], weights[k]) for k in weights)

    _trials(tmp_path, run, reference, sizes, check_visible)
