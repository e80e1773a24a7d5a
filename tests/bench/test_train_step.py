"""``drope-bench train-step`` on the tiny shards: each variant timed, and per-batch spreads."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.tiny_run import tiny


def test_train_step_bench_times_each_variant_on_the_shards(data_root: Path, tmp_path: Path) -> None:
    from drope_traj.bench.cli import main as bench_main

    out = tmp_path / "bench"
    argv = [
        "train-step",
        "--variants",
        "head_by_head",
        "rpe",
        "--repeats",
        "1",
        "--out",
        str(out),
        "--overrides",
        *[o for o in tiny(data_root) if not o.startswith(("logger", "trainer", "extras"))],
    ]
    assert bench_main(argv) == 0
    report = json.loads((out / "train_step.json").read_text())
    assert [r["variant"] for r in report["rows"]] == ["head_by_head", "rpe"]
    assert all(
        r["step_s"] > 0 and r["batch_scenes"] == 2 and r["parameters"] > 0 for r in report["rows"]
    )
    assert "| `rpe` |" in (out / "train_step.md").read_text()
    # --batches: one step on each of the first batches, with the padding they carry
    argv = [*argv[:1], "--variants", "head_by_head", "--batches", "2", *argv[6:]]
    assert bench_main([*argv, "--name", "spread"]) == 0
    row = json.loads((out / "spread.json").read_text())["rows"][0]
    assert row["batches"] == 2 and len(row["times_s"]) == 2 and 0 < row["agent_fill"] <= 1
    assert row["scene_s"] == pytest.approx(sum(row["times_s"]) / 4)
    assert "agent slots filled" in (out / "spread.md").read_text()
