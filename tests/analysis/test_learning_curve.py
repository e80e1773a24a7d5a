"""Step checkpoints of a tiny run and the learning-curve tables / figure built from them."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

from drope_traj.analysis import learning_curve
from drope_traj.apps.train import train
from drope_traj.core.fileio import write_csv
from tests.tiny_run import tiny


def test_step_checkpoints_record_scenes_seen_and_cpu_time(
    compose_cfg,
    data_root: Path,
    tmp_path: Path,
) -> None:
    curve = tmp_path / "curve"
    cfg = compose_cfg(
        "train",
        [
            *tiny(data_root),
            "trainer.max_steps=3",
            "trainer.limit_val_batches=0",
            "callbacks=none",
            "+callbacks.steps._target_=drope_traj.model.callbacks.StepCheckpoints",
            f"+callbacks.steps.dirpath={curve}",
            "+callbacks.steps.steps=[1,2]",
        ],
    )
    train(cfg)
    assert sorted(p.name for p in curve.glob("*.ckpt")) == [
        "step_000001.ckpt",
        "step_000002.ckpt",
        "step_000003.ckpt",
    ]
    records = [json.loads((curve / f"step_00000{i}.json").read_text()) for i in (1, 2, 3)]
    assert [r["scenes_seen"] for r in records] == [2, 4, 6]  # batch size 2
    assert records[0]["train_cpu_s"] <= records[2]["train_cpu_s"]
    ckpt = torch.load(curve / "step_000002.ckpt", map_location="cpu", weights_only=True)
    assert ckpt["global_step"] == 2


def _row(step: int, meta: float) -> dict[str, float]:
    row = {
        "step": step,
        "scenes_seen": 8 * step,
        "train_cpu_h": step / 1000,
        "train_wall_h": step / 2000,
    }
    row.update({c: math.nan for c, _ in learning_curve.COLUMNS})
    row.update(
        metametric=meta,
        cv_metametric=0.5,
        log_metametric=0.9,
        gap_closed=(meta - 0.5) / 0.4,
        collision_rate=0.1,
        cv_collision_rate=0.3,
        log_collision_rate=0.0,
    )
    return row


def test_curve_writes_markdown_csv_and_figure(tmp_path: Path) -> None:
    rows = [_row(100, 0.6), _row(200, 0.7)]
    write_csv(tmp_path / "lc.csv", rows, list(rows[0]))
    learning_curve.plot(rows, tmp_path / "lc.png")
    text = learning_curve.markdown(
        rows, "python -m drope_traj.analysis.learning_curve run", tmp_path, "val", "lc.png"
    )
    assert (tmp_path / "lc.png").stat().st_size > 10_000
    assert (
        (tmp_path / "lc.csv").read_text().splitlines()[0].startswith("step,scenes_seen,train_cpu_h")
    )
    assert (
        "| 200 | 1600 | 0.20 | 0.700 | 0.500 |" in text
        and "floor (constant velocity) 0.500" in text
    )


def test_eval_command_reuses_the_run_overrides(tmp_path: Path) -> None:
    (tmp_path / ".hydra").mkdir()
    (tmp_path / ".hydra" / "overrides.yaml").write_text(
        "- experiment=converge\n- hydra.run.dir=x\n- seed=3\n"
    )
    cmd = learning_curve.eval_command(
        tmp_path, tmp_path / "a.ckpt", tmp_path / "out", "val", ["model.num_eval_rollouts=4"]
    )
    assert "experiment=converge" in cmd and "seed=3" in cmd and "split=val" in cmd
    assert (
        not any(c.startswith("hydra.run.dir=x") for c in cmd)
        and cmd[-1] == "model.num_eval_rollouts=4"
    )
