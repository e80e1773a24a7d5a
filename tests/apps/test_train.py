"""The train app end to end on tiny shards: every variant and experiment runs, sweeps, resumes,
fine-tunes from another run, takes the labeller's weights from the shards."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from unittest.mock import patch

import hydra
import lightning as L
import pytest
import torch
from omegaconf import OmegaConf

from drope_traj.apps.eval import evaluate
from drope_traj.apps.train import label_weights_from_shards, train
from drope_traj.core.errors import UsageError
from drope_traj.core.paths import CONF_DIR, PROJECT_ROOT
from tests.tiny_run import read_record, tiny, two_steps_with_last_checkpoint, with_callback

VARIANTS = ["head_by_head", "intra_head", "rpe", "rope_only", "scene_centric"]


@pytest.mark.parametrize("variant", VARIANTS)
def test_fast_dev_run_every_variant(compose_cfg, data_root: Path, variant: str) -> None:
    cfg = compose_cfg(
        "train",
        [*tiny(data_root), f"model={variant}", "trainer.fast_dev_run=true", "callbacks=none"],
    )
    metrics = train(cfg)
    assert math.isfinite(metrics["train/loss"]) and math.isfinite(metrics["val/agent_minADE"])
    assert "val/cv_agent_minADE" in metrics


def test_fit_writes_checkpoints_metrics_pictures_then_eval_scores_it(
    compose_cfg, data_root: Path
) -> None:
    cfg = compose_cfg("train", [*tiny(data_root), "trainer.max_epochs=1"])
    out = Path(cfg.paths.output_dir)
    metrics = train(cfg)
    assert {"val/agent_minADE", "val/cv_agent_minADE", "val/loss"} <= set(
        json.loads((out / "metrics.json").read_text())
    )
    assert metrics["val/agent_minADE"] > 0
    assert (out / "checkpoints" / "last.ckpt").is_file()
    assert list((out / "rollouts").glob("val_*.png"))
    assert (out / "csv" / "version_0" / "metrics.csv").is_file()

    ecfg = compose_cfg(
        "eval",
        [
            *tiny(data_root),
            f"ckpt_path={out / 'checkpoints' / 'last.ckpt'}",
            "num_pictures=1",
            "gif=false",
        ],
    )
    scores = evaluate(ecfg)
    assert scores["test/agent_minADE"] > 0 and scores["test/cv_agent_minADE"] > 0
    eout = Path(ecfg.paths.output_dir)
    assert "test/cv_agent_minADE" in (eout / "metrics.md").read_text()
    assert list((eout / "rollouts").glob("test_*.png"))


def test_resume_continues_at_saved_step_with_same_data_order(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    """6 batches per epoch; stop after 3, resume from the mid-epoch checkpoint, compare with a
    straight run."""
    common = [
        *tiny(data_root),
        "trainer.max_epochs=1",
        "trainer.limit_val_batches=0",
        "model.scheduler=null",
        "callbacks=none",
        "+callbacks.ckpt._target_=lightning.pytorch.callbacks.ModelCheckpoint",
        "+callbacks.ckpt.save_last=true",
        "+callbacks.ckpt.every_n_train_steps=3",
        "+callbacks.ckpt.save_top_k=-1",
        "+callbacks.record._target_=tests.tiny_run.RecordScenarios",
    ]
    straight = tmp_path / "straight.jsonl"
    train(
        compose_cfg(
            "train",
            [
                *common,
                f"+callbacks.record.path={straight}",
                f"+callbacks.ckpt.dirpath={tmp_path / 'a'}",
            ],
        )
    )
    first = tmp_path / "first.jsonl"
    train(
        compose_cfg(
            "train",
            [
                *common,
                f"+callbacks.record.path={first}",
                "trainer.max_steps=3",
                f"+callbacks.ckpt.dirpath={tmp_path / 'b'}",
            ],
        )
    )
    resumed = tmp_path / "resumed.jsonl"
    train(
        compose_cfg(
            "train",
            [
                *common,
                f"+callbacks.record.path={resumed}",
                f"ckpt_path={tmp_path / 'b' / 'last.ckpt'}",
                f"+callbacks.ckpt.dirpath={tmp_path / 'c'}",
            ],
        )
    )
    full, head, tail = read_record(straight), read_record(first), read_record(resumed)
    assert sorted(full) == list(range(6)) and sorted(head) == [0, 1, 2]
    assert min(tail) == 3, "the resumed run must start at the saved global step"
    assert {**head, **tail} == full, "resumed run must see the remaining scenes in the same order"


def _two_job_sweep(root: Path, sweep: Path) -> list[str]:
    """``-m model=rpe,head_by_head`` on the tiny data, one epoch of 2 batches, into ``sweep``."""
    return [
        "-m",
        "model=rpe,head_by_head",
        *tiny(root),
        "trainer.max_epochs=1",
        "trainer.limit_train_batches=2",
        "trainer.limit_val_batches=1",
        "callbacks=none",
        f"hydra.sweep.dir={sweep}",
    ]


def _check_sweep(sweep: Path) -> None:
    runs = sorted(p.parent for p in sweep.glob("*/metrics.json"))
    assert len(runs) == 2, list(sweep.iterdir())
    chosen = {OmegaConf.load(r / ".hydra" / "hydra.yaml").hydra.runtime.choices.model for r in runs}
    assert chosen == {"rpe", "head_by_head"}
    for run in runs:
        assert "val/agent_minADE" in json.loads((run / "metrics.json").read_text())
        assert (run / "csv" / "version_0" / "metrics.csv").is_file()


def test_two_job_multirun_in_process(
    data_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``-m model=rpe,head_by_head`` through the real ``@hydra.main`` entry (basic launcher)."""
    from hydra.core.global_hydra import GlobalHydra

    from drope_traj.apps.train import main

    sweep = tmp_path / "sweep"
    monkeypatch.setenv("PROJECT_ROOT", str(tmp_path))
    monkeypatch.setattr(sys, "argv", ["drope-train", *_two_job_sweep(data_root, sweep)])
    GlobalHydra.instance().clear()
    main()
    GlobalHydra.instance().clear()
    _check_sweep(sweep)


@pytest.mark.slow
def test_two_job_multirun_gives_two_run_dirs_with_metrics(data_root: Path, tmp_path: Path) -> None:
    """The same sweep as a user types it, in a fresh interpreter."""
    sweep = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "drope_traj.apps.train", *_two_job_sweep(data_root, sweep)]
    env = {**os.environ, "PROJECT_ROOT": str(tmp_path)}
    proc = subprocess.run(
        cmd, cwd=PROJECT_ROOT, env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    _check_sweep(sweep)


@pytest.mark.slow
def test_ddp_sim_two_processes(compose_cfg, data_root: Path) -> None:
    """trainer=ddp_sim: 2 gloo processes split the shards, metrics are reduced across them."""
    cfg = compose_cfg(
        "train",
        [
            *tiny(data_root),
            "trainer=ddp_sim",
            "trainer.max_epochs=1",
            "trainer.limit_train_batches=2",
            "callbacks=none",
        ],
    )
    metrics = train(cfg)
    assert math.isfinite(metrics["val/agent_minADE"]) and math.isfinite(
        metrics["val/cv_agent_minADE"]
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "experiment", sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml"))
)
def test_every_experiment_runs_with_fast_dev_run(
    compose_cfg, data_root: Path, experiment: str
) -> None:
    """Each experiment file trains and validates one batch (on the tiny data), not only composes."""
    # init_from (the closed-loop fine-tuning) names a run of this machine: start from fresh weights
    cfg = compose_cfg(
        "train",
        [
            f"experiment={experiment}",
            *tiny(data_root),
            "trainer.fast_dev_run=true",
            "logger=csv",
            "test=false",
            "init_from=null",
        ],
    )
    metrics = train(cfg)
    assert math.isfinite(metrics["train/loss"])
    if cfg.model.closed_loop is not None:
        assert math.isfinite(metrics["train/closed_loop_drift"])


def test_closed_loop_fine_tuning_starts_from_the_weights_of_a_teacher_forced_run(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    ckpt = [
        "callbacks.step_checkpoints=null",
        "logger=csv",
        "test=false",
        "trainer.val_check_interval=2",
        "trainer.limit_val_batches=1",
    ]
    first = compose_cfg(
        "train", ["experiment=converge", *tiny(data_root), "trainer.max_steps=2", *ckpt]
    )
    train(first)
    start = tmp_path / "tf.ckpt"  # both runs write into the fixture's one output folder
    shutil.copy(tmp_path / "output" / "checkpoints" / "last.ckpt", start)
    weights = torch.load(start, weights_only=True)["state_dict"]
    seen: dict = {}

    class Probe(L.Callback):
        def on_train_start(self, trainer, pl_module) -> None:
            seen.update({k: v.clone() for k, v in pl_module.state_dict().items()})

    second = compose_cfg(
        "train",
        [
            "experiment=converge_closed_loop",
            *tiny(data_root),
            "trainer.max_steps=2",
            f"init_from={start}",
            *ckpt,
        ],
    )
    with patch.object(L.Trainer, "__init__", with_callback(Probe())):
        metrics = train(second)
    assert seen.keys() == weights.keys() and all(torch.equal(seen[k], weights[k]) for k in weights)
    assert math.isfinite(metrics["train/closed_loop_drift"])
    with pytest.raises(UsageError, match="either ckpt_path .* or init_from"):
        train(
            compose_cfg(
                "train",
                [
                    "experiment=converge_closed_loop",
                    *tiny(data_root),
                    f"init_from={start}",
                    f"ckpt_path={start}",
                ],
            )
        )
    with pytest.raises(UsageError, match="init_from=.*no such file"):
        train(
            compose_cfg(
                "train",
                [
                    "experiment=converge_closed_loop",
                    *tiny(data_root),
                    f"init_from={tmp_path / 'missing.ckpt'}",
                ],
            )
        )


def test_training_labels_must_weigh_errors_as_the_shards_labeller_did(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    """Recovery relabels with its own copy of the labeller's weights: a copy that differs from
    the shards' manifest is refused before training, naming the override."""
    recovery = (
        "model.recovery={_target_: drope_traj.model.recovery.HeadingRecovery,"
        "probability: 0.25,heading_weight: 1.0}"
    )
    args = [*two_steps_with_last_checkpoint(data_root, tmp_path / "ck"), recovery]
    with pytest.raises(UsageError, match=r"pass model\.recovery\.heading_weight=10\.0"):
        train(compose_cfg("train", args))


def test_training_labels_take_the_shards_labeller_weights_when_left_out(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    """The labeller's weights have one home, the preprocessing config in the manifest: recovery
    and closed-loop training that leave them out get the manifest's values."""
    root = tmp_path / "data"
    for split in ("train", "val", "test"):
        shutil.copytree(data_root / split, root / split)
    manifest_path = root / "train" / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["config"]["scene"]["heading_weight"] = 1.0  # as `scene.heading_weight=1` writes it
    manifest_path.write_text(json.dumps(manifest))
    parts = [
        "model.recovery={_target_: drope_traj.model.recovery.HeadingRecovery,probability: 0.25}",
        "model.closed_loop={_target_: drope_traj.model.closed_loop.ClosedLoopTraining,top_k: 3}",
    ]
    cfg = compose_cfg("train", [*two_steps_with_last_checkpoint(root, tmp_path / "ck"), *parts])
    label_weights_from_shards(cfg, hydra.utils.instantiate(cfg.data))
    for part in ("recovery", "closed_loop"):
        built = hydra.utils.instantiate(cfg.model[part])
        assert (built.heading_weight, built.speed_weight) == (1.0, 0.01)
    cfg.model.recovery.heading_weight = 10.0  # set by hand, against the manifest
    with pytest.raises(UsageError, match=r"pass model\.recovery\.heading_weight=1\.0 or leave"):
        label_weights_from_shards(cfg, hydra.utils.instantiate(cfg.data))
