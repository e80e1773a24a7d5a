"""``drope-bench collisions`` on a tiny run's checkpoint: model, constant velocity and log counted
on the same pairs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hydra.core.global_hydra import GlobalHydra

from drope_traj.apps.train import train
from tests.tiny_run import tiny, two_steps_with_last_checkpoint


def test_collision_bench_counts_model_cv_and_log_on_the_same_pairs(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    from drope_traj.bench.cli import main as bench_main

    ckpt_dir = tmp_path / "ckpt"
    train(compose_cfg("train", two_steps_with_last_checkpoint(data_root, ckpt_dir)))
    GlobalHydra.instance().clear()  # the suite composes its own config, as from the shell
    out = tmp_path / "bench"
    overrides = [o for o in tiny(data_root) if not o.startswith(("logger", "trainer", "extras"))]
    argv = ["collisions", "--ckpt", str(ckpt_dir / "last.ckpt"), "--split", "test"]
    argv += ["--batches", "2", "--rollouts", "2", "--out", str(out), "--overrides", *overrides]
    assert bench_main(argv) == 0
    report = json.loads((out / "collisions.json").read_text())
    counts = report["counts"]
    assert counts["model"]["pairs"] == counts["cv"]["pairs"] == 2 * counts["log"]["pairs"] > 0
    first = report["rows"][0]
    assert first["kind"] == "all" and 0.0 <= first["model_rate"] <= 1.0
    # the kinds split the collisions without a remainder
    for src in ("model", "cv", "log"):
        kinds = sum(r[f"{src}_rate"] for r in report["rows"][1:])
        assert kinds == pytest.approx(first[f"{src}_rate"])
    assert "| rear end |" in (out / "collisions.md").read_text()
    assert (out / "collisions.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
