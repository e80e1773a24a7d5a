"""Helpers the thin Hydra apps share: the entry-point wrapper that reports a user error in one
line (:func:`hydra_app`), instantiate lists, log hyperparameters, print the config. (The
checkpoint checks: :mod:`drope_traj.model.checkpoint_io`.)

After the lightning-hydra-template's ``src/utils`` (ashleve/lightning-hydra-template), cut to
what drope-traj's apps use. Exit codes: :mod:`drope_traj.core.errors`.
"""

from __future__ import annotations

import functools
import logging
import os
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import hydra
from omegaconf import DictConfig, OmegaConf

from drope_traj.apps import config
from drope_traj.core.allocator import keep_large_blocks_in_heap
from drope_traj.core.errors import classify
from drope_traj.core.fileio import atomic_write_json
from drope_traj.core.paths import CONF_DIR
from drope_traj.core.quiet import quiet_third_party

if TYPE_CHECKING:
    from lightning import LightningModule, Trainer
    from lightning.pytorch.loggers import Logger

log = logging.getLogger(__name__)

#: Where the running app writes (named in a "disk full" line whose OSError names no file).
_OUTPUTS: list[str] = []

_REPORTING = "DROPE_ONE_LINE_ERRORS"  # set while an entry point reports errors itself


def _multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def _report_and_exit(prog: str, exc: BaseException) -> None:
    """Print ``exc`` in one line and exit with its code when
    :func:`drope_traj.core.errors.classify` knows it."""
    found = classify(exc, _OUTPUTS)
    if found is None:
        return
    code, line = found
    sys.stdout.flush()
    print(f"{prog}: error: {line}", file=sys.stderr)
    sys.exit(code)


def hydra_app(
    config_name: str, prog: str
) -> Callable[[Callable[[DictConfig], Any]], Callable[..., Any]]:
    """``@hydra.main`` for drope-traj's apps, reporting a user error in one line.

    ``@hydra_app("train", "drope-train")`` composes ``conf/train.yaml``. A usage, data or I/O
    error (:func:`drope_traj.core.errors.classify`), raised while Hydra composes the config or
    while the app runs, prints ``<prog>: error: <one line>`` on stderr and exits with the code of
    :mod:`drope_traj.core.errors`; any other exception is a bug and keeps its full traceback. With
    ``HYDRA_FULL_ERROR=1`` every error raises with its full traceback. Called with a config
    (``main(cfg)``) the task runs directly, as with ``hydra.main``.
    """

    def decorate(task: Callable[[DictConfig], Any]) -> Callable[..., Any]:
        @functools.wraps(task)
        def task_with_outputs(cfg: DictConfig) -> Any:
            quiet_third_party()  # after Hydra set up logging, before anything warns
            _OUTPUTS.clear()
            for key in ("output_dir", "paths.output_dir"):
                value = OmegaConf.select(cfg, key, throw_on_missing=False, default=None)
                if isinstance(value, str) and value not in _OUTPUTS:
                    _OUTPUTS.append(value)
            if os.environ.get(_REPORTING) != "1" or _multirun():
                return task(
                    cfg
                )  # a multirun's failed job: Hydra names its overrides, then entry reports
            try:
                return task(cfg)
            except Exception as exc:  # noqa: BLE001 - classified, anything else re-raised
                _report_and_exit(prog, exc)
                raise

        hydra_main = hydra.main(
            config_path=str(CONF_DIR), config_name=config_name, version_base="1.3"
        )(task_with_outputs)

        @functools.wraps(task)
        def entry(cfg: DictConfig | None = None) -> Any:
            keep_large_blocks_in_heap()  # before the first large tensor (drope_traj.core.allocator)
            config.register()  # the schemas and resolvers the config tree names
            if cfg is not None:
                return hydra_main(cfg)
            if os.environ.get("HYDRA_FULL_ERROR") == "1":
                return hydra_main()
            os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra re-raises; this wrapper reports
            os.environ[_REPORTING] = "1"
            try:
                return hydra_main()
            except Exception as exc:  # noqa: BLE001 - classified below, anything else re-raised
                _report_and_exit(prog, exc)
                raise
            finally:
                os.environ.pop("HYDRA_FULL_ERROR", None)
                os.environ.pop(_REPORTING, None)

        return entry

    return decorate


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


def rank_zero(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Lightning's ``rank_zero_only`` around ``fn``, imported at the first call.

    ``drope-generate`` and ``drope-preprocess`` share this module but never touch Lightning, whose
    import cost each of them 3-5 s (``results/quickstart_time.md``); so nothing here imports it
    before a training app needs it.
    """

    @functools.wraps(fn)
    def wrapped(*args: Any, **kwargs: Any) -> Any:
        from lightning.pytorch.utilities import rank_zero_only

        return rank_zero_only(fn)(*args, **kwargs)

    return wrapped


def apply_extras(cfg: DictConfig) -> None:
    """Optional start-up utilities from ``cfg.extras`` (silence warnings, print the config)."""
    if cfg.extras.ignore_warnings:
        warnings.filterwarnings("ignore")
    if cfg.extras.print_config:
        print_config(cfg)


@rank_zero
def print_config(cfg: DictConfig) -> None:
    """Print the resolved config as YAML (rich) and save it beside the run's outputs."""
    from rich.console import Console
    from rich.syntax import Syntax

    text = OmegaConf.to_yaml(cfg, resolve=True)
    Console(file=sys.stdout).print(Syntax(text, "yaml", theme="ansi_dark"))
    out = Path(cfg.paths.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config_tree.yaml").write_text(text)


@rank_zero
def log_hyperparameters(cfg: DictConfig, model: LightningModule, trainer: Trainer) -> None:
    """Send the resolved config and the parameter counts to every logger of ``trainer``.

    Everything that changes numerics is in the config, so this is the full record of a run.
    """
    if not trainer.loggers:
        return
    hparams = {
        k: OmegaConf.to_container(cfg[k], resolve=True)
        for k in ("data", "model", "trainer", "callbacks")
        if k in cfg
    }
    hparams.update({k: cfg.get(k) for k in ("task_name", "tags", "ckpt_path", "seed")})
    params = list(model.parameters())
    hparams["model/params/total"] = sum(p.numel() for p in params)
    hparams["model/params/trainable"] = sum(p.numel() for p in params if p.requires_grad)
    for logger in trainer.loggers:
        logger.log_hyperparams(hparams)


@rank_zero
def write_metrics(metrics: dict[str, float], path: Path) -> None:
    """Write ``metrics`` as JSON atomically (sorted keys, indent 2)."""
    atomic_write_json(path, metrics, indent=2)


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
    "hydra_app",
    "finish_loggers",
    "instantiate_group",
    "log_hyperparameters",
    "print_config",
    "scalar_metrics",
    "write_metrics",
]
