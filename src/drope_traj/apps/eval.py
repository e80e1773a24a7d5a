"""``drope-eval``: score a checkpoint closed loop on a split (``conf/eval.yaml``).

Thin app: compose, check, load the weights, run ``Trainer.test`` (every batch is rolled out),
then print and save the metrics table (the model's realism and minADE between a constant-velocity
rollout's and the logged future's on the same scenes, with the gap closed), rollout PNGs and a
GIF, and optionally a WOSAC submission. Example::

    drope-eval experiment=quickstart ckpt_path=logs/quickstart/runs/<run>/checkpoints/last.ckpt

Pass the same ``experiment`` / ``model`` / ``data`` overrides the checkpoint was trained with;
one-line errors and exit codes as every app's (``drope_traj.core.errors``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import lightning as L
from omegaconf import DictConfig

from drope_traj.apps.config import validate_targets
from drope_traj.apps.runtime import (
    apply_extras,
    finish_loggers,
    hydra_app,
    instantiate_group,
    scalar_metrics,
    write_metrics,
)
from drope_traj.core.errors import UsageError, one_line
from drope_traj.core.fileio import write_csv
from drope_traj.model.callbacks import RolloutPictures
from drope_traj.model.checkpoint_io import load_checkpoint
from drope_traj.model.submission import SubmissionWriter

log = logging.getLogger(__name__)


#: Rows of the headline table: (metric suffix, label). Realism rows get the references' columns.
HEADLINE = (
    ("metametric", "realism meta-metric ↑"),
    ("kinematic_metrics", "kinematic ↑"),
    ("interactive_metrics", "interactive ↑"),
    ("map_based_metrics", "map-based ↑"),
    ("simulated_collision_rate", "collision rate ↓"),
    ("simulated_offroad_rate", "off-road rate ↓"),
    ("simulated_traffic_light_violation_rate", "red-light rate ↓"),
    ("min_average_displacement_error", "minADE, WOSAC (10 Hz, best rollout) ↓"),
    ("own_lane_offset_1s", "offset from the log's lane after 1 s, m (moving scored vehicles) ↓"),
    ("own_lane_offset_2s", "offset from the log's lane after 2 s, m ↓"),
    ("own_lane_offset_4s", "offset from the log's lane after 4 s, m ↓"),
    ("own_lane_offset_8s", "offset from the log's lane after 8 s, m ↓"),
    ("lane_offset_1s", "offset from the nearest lane after 1 s, m (saturates) ↓"),
    ("lane_offset_4s", "offset from the nearest lane after 4 s, m ↓"),
    ("lane_offset_8s", "offset from the nearest lane after 8 s, m ↓"),
)


def _cell(value: float | None) -> str:
    return "—" if value is None else f"{value:.4f}"


def metrics_table(metrics: dict[str, float], split: str) -> str:
    """Markdown tables: the model between constant velocity and the log, then every metric.

    The first table places each realism number between its floor (constant-velocity rollouts)
    and its ceiling (the logged future as every rollout) on the same scenes, with the gap
    closed; the per-agent 2 Hz minADE follows with its constant-velocity value. The second
    table lists every scalar.
    """
    p = f"{split}/"
    lines = ["| metric | model | const. velocity | log | gap closed |", "|---|---|---|---|---|"]
    for key, label in HEADLINE:
        if p + key in metrics:
            lines.append(
                f"| {label} | {_cell(metrics[p + key])} | {_cell(metrics.get(p + 'cv/' + key))} "
                f"| {_cell(metrics.get(p + 'log/' + key))} "
                f"| {_cell(metrics.get(p + 'gap_closed/' + key))} |"
            )
    if p + "agent_minADE" in metrics:
        lines.append(
            "| minADE, per agent (2 Hz, best rollout per agent) ↓ "
            f"| {_cell(metrics[p + 'agent_minADE'])} "
            f"| {_cell(metrics.get(p + 'cv_agent_minADE'))} | 0.0000 | — |"
        )
    lines += ["", "| metric | value |", "|---|---|"]
    lines += [f"| {k} | {metrics[k]:.4f} |" for k in sorted(metrics)]
    return "\n".join(lines)


def evaluate(cfg: DictConfig) -> dict[str, float]:
    """Closed-loop evaluation of ``cfg.ckpt_path`` on ``cfg.split``.

    Returns:
        the metrics (also written to ``<output_dir>/metrics.json`` and ``metrics.md``).
    """
    validate_targets(cfg)
    if cfg.split not in ("test", "val"):
        raise UsageError(f"split must be 'test' or 'val', got {cfg.split!r}")
    if cfg.ckpt_path is None:
        raise UsageError("ckpt_path is not set: pass ckpt_path=<run>/checkpoints/last.ckpt")
    checkpoint = load_checkpoint(cfg.ckpt_path)
    apply_extras(cfg)
    if cfg.seed is not None:
        L.seed_everything(cfg.seed, workers=True)
    out = Path(cfg.paths.output_dir)
    datamodule = hydra.utils.instantiate(cfg.data)
    model = hydra.utils.instantiate(cfg.model)
    model.check_checkpoint_settings(checkpoint, f"ckpt_path={cfg.ckpt_path}")
    try:
        model.load_state_dict(checkpoint["state_dict"])
    except RuntimeError as exc:
        raise UsageError(
            f"ckpt_path={cfg.ckpt_path} does not fit the model config (pass the experiment/model "
            f"overrides it was trained with): {one_line(exc)}"
        ) from None
    callbacks = [RolloutPictures(str(out / "rollouts"), num_scenes=cfg.num_pictures, gif=cfg.gif)]
    if cfg.get("progress") is not None:
        callbacks.append(hydra.utils.instantiate(cfg.progress))
    if cfg.submission is not None:
        metadata = hydra.utils.instantiate(cfg.submission)
        callbacks.append(
            SubmissionWriter(out / "submission", metadata, model.hparams.num_eval_rollouts)
        )
    loggers = instantiate_group(cfg.get("logger"), "logger")
    trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
    try:
        if cfg.split == "test":
            trainer.test(model, datamodule=datamodule)
        elif cfg.split == "val":
            datamodule.setup("validate")
            trainer.test(model, dataloaders=datamodule.val_dataloader())
        else:
            raise ValueError(f"split must be 'test' or 'val', got {cfg.split!r}")
    finally:
        finish_loggers(loggers)
    metrics = {
        k.replace("test/", f"{cfg.split}/"): v
        for k, v in scalar_metrics(trainer.callback_metrics).items()
    }
    table = metrics_table(metrics, cfg.split)
    if trainer.is_global_zero:
        print(
            f"\nClosed-loop evaluation of {cfg.ckpt_path} on '{cfg.split}' "
            f"({model.hparams.num_eval_rollouts} rollouts per scene)\n{table}\n"
        )
        (out / "metrics.md").write_text(table + "\n")
        log.info("rollout pictures: %s", [str(p) for p in callbacks[0].paths])
    write_metrics(metrics, out / "metrics.json")
    rows = model.per_scenario.get("test", [])  # the model's, CV's and the log's per scenario
    if rows and trainer.is_global_zero:
        write_csv(out / "per_scenario.csv", rows, list(rows[0]))
    return metrics


@hydra_app("eval", "drope-eval")
def main(cfg: DictConfig) -> None:
    """Console entry point."""
    evaluate(cfg)


if __name__ == "__main__":
    main()
