"""Helpers the thin Hydra apps share: instantiate lists, log hyperparameters, print the config.

After the lightning-hydra-template's ``src/utils`` (ashleve/lightning-hydra-template), cut to
what drope-traj's apps use.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import warnings
from pathlib import Path
from typing import Any

import hydra
from lightning import LightningModule, Trainer
from lightning.pytorch.loggers import Logger
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)


def instantiate_group(cfg: DictConfig | None, group: str) -> list[Any]:
    """Instantiate every ``_target_`` entry of a dict-of-components group (callbacks, loggers).

    An entry set to ``null`` (e.g. ``callbacks.rollout_pictures: null`` in an experiment) is
    switched off.

    Raises:
        TypeError: if an entry is not a config node with ``_target_``, naming the key.
    """
    out: list[Any] = []
    for name, node in (cfg or {}).items():
        if node is None:
            continue
        if not isinstance(node, DictConfig) or "_target_" not in node:
            raise TypeError(f"{group}.{name} must be a config node with a _target_, got {node!r}")
        log.info("instantiating %s.%s <%s>", group, name, node._target_)
        out.append(hydra.utils.instantiate(node))
    return out


def apply_extras(cfg: DictConfig) -> None:
    """Optional start-up utilities from ``cfg.extras`` (silence warnings, print the config)."""
    if cfg.extras.ignore_warnings:
        warnings.filterwarnings("ignore")
    if cfg.extras.print_config:
        print_config(cfg)


@rank_zero_only
def print_config(cfg: DictConfig) -> None:
    """Print the resolved config as YAML (rich) and save it beside the run's outputs."""
    from rich.console import Console
    from rich.syntax import Syntax

    text = OmegaConf.to_yaml(cfg, resolve=True)
    Console(file=sys.stdout).print(Syntax(text, "yaml", theme="ansi_dark"))
    out = Path(cfg.paths.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config_tree.yaml").write_text(text)


@rank_zero_only
def log_hyperparameters(cfg: DictConfig, model: LightningModule, trainer: Trainer) -> None:
    """Send the resolved config and the parameter counts to every logger of ``trainer``.

    Everything that changes numerics is in the config, so this is the full record of a run.
    """
    if not trainer.loggers:
        return
    hparams = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in ("data", "model", "trainer", "callbacks")
               if k in cfg}
    hparams.update({k: cfg.get(k) for k in ("task_name", "tags", "ckpt_path", "seed")})
    params = list(model.parameters())
    hparams["model/params/total"] = sum(p.numel() for p in params)
    hparams["model/params/trainable"] = sum(p.numel() for p in params if p.requires_grad)
    for logger in trainer.loggers:
        logger.log_hyperparams(hparams)


@rank_zero_only
def write_metrics(metrics: dict[str, float], path: Path) -> None:
    """Write ``metrics`` as JSON atomically (tmp + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def finish_loggers(loggers: list[Logger]) -> None:
    """Close dashboard runs so that the next job of a multirun starts its own."""
    for logger in loggers:
        logger.finalize("success")
    if "wandb" in sys.modules:
        import wandb

        if wandb.run is not None:
            wandb.finish()


def scalar_metrics(metrics: dict[str, Any]) -> dict[str, float]:
    """``trainer.callback_metrics`` as plain floats."""
    return {k: float(v) for k, v in metrics.items()}


__all__ = [
    "apply_extras",
    "finish_loggers",
    "instantiate_group",
    "log_hyperparameters",
    "print_config",
    "scalar_metrics",
    "write_metrics",
]
