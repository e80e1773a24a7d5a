"""``drope-train``: fit DRoPE-Traj from the Hydra config tree ``conf/train.yaml``.

Thin app: compose, check, instantiate, call ``Trainer.fit``, return the metrics. Examples::

    drope-train experiment=quickstart
    drope-train -m model=rpe,intra_head,head_by_head      # one run dir + dashboard run per job
    drope-train ckpt_path=logs/train/runs/<run>/checkpoints/last.ckpt
    drope-train experiment=converge_closed_loop \\
        init_from=<teacher-forced run>/checkpoints/curve/step_001000.ckpt

See ``conf/train.yaml`` for the groups, ``drope_traj.apps.config`` for the start-up checks and
``drope_traj.core.errors`` for the one-line errors and exit codes.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import lightning as L
from omegaconf import DictConfig, open_dict

from drope_traj.apps.config import validate_targets
from drope_traj.apps.runtime import (
    apply_extras,
    finish_loggers,
    hydra_app,
    instantiate_group,
    log_hyperparameters,
    scalar_metrics,
    write_metrics,
)
from drope_traj.core.errors import ConfigValueError, UsageError
from drope_traj.model.checkpoint_io import check_resume, init_weights

log = logging.getLogger(__name__)


def train(cfg: DictConfig) -> dict[str, float]:
    """Fit (and optionally test) the model ``cfg`` describes.

    Returns:
        the trainer's final logged metrics (also written to ``<output_dir>/metrics.json``).
    """
    validate_targets(cfg)
    check_resume(cfg)  # a Lightning checkpoint, finite, not past trainer.max_steps
    if cfg.get("init_from") and cfg.ckpt_path:
        raise UsageError(
            "set either ckpt_path (resume a run) or init_from (start a new run from its "
            "weights), not both"
        )
    apply_extras(cfg)
    if cfg.seed is not None:
        L.seed_everything(cfg.seed, workers=True)
    datamodule = hydra.utils.instantiate(cfg.data)
    if cfg.train:
        label_weights_from_shards(cfg, datamodule)  # before the model copies them
    model = hydra.utils.instantiate(cfg.model)
    if cfg.get("init_from"):
        init_weights(model, cfg.init_from)
    loggers = instantiate_group(cfg.get("logger"), "logger")
    trainer = hydra.utils.instantiate(
        cfg.trainer,
        callbacks=instantiate_group(cfg.get("callbacks"), "callbacks"),
        logger=loggers or False,
    )
    log_hyperparameters(cfg, model, trainer)
    try:
        if cfg.train:
            trainer.fit(model, datamodule=datamodule, ckpt_path=cfg.ckpt_path, weights_only=True)
        metrics = scalar_metrics(trainer.callback_metrics)
        if cfg.test:
            best = (
                trainer.checkpoint_callback.best_model_path if trainer.checkpoint_callback else ""
            )
            trainer.test(model, datamodule=datamodule, ckpt_path=best or None, weights_only=True)
            metrics.update(scalar_metrics(trainer.callback_metrics))
    finally:
        finish_loggers(loggers)
    write_metrics(metrics, Path(cfg.paths.output_dir) / "metrics.json")
    log.info("final metrics: %s", metrics)
    return metrics


def label_weights_from_shards(cfg: DictConfig, datamodule: L.LightningDataModule) -> None:
    """Labels made in training (``model.recovery``, ``model.closed_loop``) weigh heading and
    speed errors as the labeller of the training shards did, so that one action has one
    definition: the weights' home is the preprocessing config (``scene.heading_weight``,
    ``scene.speed_weight``), recorded in the training manifest. A part that leaves them out
    gets the manifest's values; one that sets them must agree.

    Raises:
        ConfigValueError: naming the ``model`` key, both values and the override to pass.
    """
    manifest = getattr(datamodule, "manifest", None)
    parts = [name for name in ("recovery", "closed_loop") if cfg.model.get(name) is not None]
    if manifest is None or not parts:
        return
    scene = manifest("train")["config"].get("scene", {})
    for name in parts:
        node = cfg.model[name]
        for key in ("heading_weight", "speed_weight"):
            made, used = scene.get(key), node.get(key)
            if made is None:
                continue
            if used is None:
                with open_dict(node):
                    node[key] = float(made)
            elif float(made) != float(used):
                raise ConfigValueError(
                    f"model.{name}.{key}={used}, but the training shards in "
                    f"{datamodule.dirs['train']} were labelled with scene.{key}={made}; "
                    f"pass model.{name}.{key}={made} or leave it out"
                )


@hydra_app("train", "drope-train")
def main(cfg: DictConfig) -> float | None:
    """Console entry point; returns the optimised metric for the Optuna sweeper."""
    metrics = train(cfg)
    return metrics.get(cfg.optimized_metric) if cfg.optimized_metric else None


if __name__ == "__main__":
    main()
