"""Helpers the thin Hydra apps share: the entry-point wrapper that reports a user error in one
line (:func:`hydra_app`), checkpoint checks, instantiate lists, log hyperparameters, print the
config.

After the lightning-hydra-template's ``src/utils`` (ashleve/lightning-hydra-template), cut to
what drope-traj's apps use. Exit codes: :mod:`drope_traj.core.errors`.
"""

from __future__ import annotations

import functools
import logging
import os
import pickle
import sys
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import hydra
from omegaconf import DictConfig, OmegaConf

from drope_traj.apps import config
from drope_traj.core.allocator import keep_large_blocks_in_heap
from drope_traj.core.errors import ConfigValueError, DataError, UsageError, classify, one_line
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


_LIGHTNING_SPECIAL = {"last", "best", "hpc", "registry"}


def check_checkpoint(path: str | os.PathLike, key: str = "ckpt_path") -> Path:
    """Check that ``path`` is a complete PyTorch checkpoint before anything loads it.

    Raises:
        UsageError: ``path`` does not exist or is a folder.
        DataError: empty, truncated, damaged, or not a checkpoint (not a zip archive); the
            message names ``key=path``.
    """
    p = Path(path)
    if not p.exists():
        raise UsageError(f"{key}={path}: no such file (expected a .ckpt written by drope-train)")
    if p.is_dir():
        raise UsageError(
            f"{key}={path}: is a folder, expected a .ckpt file (e.g. <run>/checkpoints/last.ckpt)"
        )
    try:
        with open(p, "rb") as fh:  # zipfile.is_zipfile swallows an unreadable file's error
            fh.read(4)
    except PermissionError:
        raise UsageError(
            f"{key}={path}: permission denied (the file cannot be read by this user)"
        ) from None
    size = p.stat().st_size
    if size == 0:
        raise DataError(f"{key}={path}: empty file (0 bytes), expected a PyTorch checkpoint")
    if not zipfile.is_zipfile(p):
        raise DataError(
            f"{key}={path}: not a PyTorch checkpoint ({size} bytes, no zip archive: truncated, "
            "damaged or another kind of file)"
        )
    try:
        with zipfile.ZipFile(p) as archive:
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise DataError(f"{key}={path}: damaged checkpoint ({exc})") from None
    if bad is not None:
        raise DataError(f"{key}={path}: damaged checkpoint (member {bad} fails its CRC)")
    return p


def check_ckpt_path(cfg: DictConfig, key: str = "ckpt_path") -> None:
    """:func:`check_checkpoint` on ``cfg[key]`` unless it is null or one of Lightning's names."""
    value = cfg.get(key)
    if value is not None and str(value) not in _LIGHTNING_SPECIAL:
        check_checkpoint(str(value), key)


def check_resume(cfg: DictConfig) -> None:
    """``drope-train``'s start-up check of ``ckpt_path`` (resume): :func:`check_ckpt_path`, and
    for a file :func:`check_resumable` against ``trainer.max_steps`` when the run trains."""
    check_ckpt_path(cfg)
    value = cfg.get("ckpt_path")
    if value is not None and str(value) not in _LIGHTNING_SPECIAL and cfg.get("train", True):
        trainer = cfg.get("trainer") or {}
        check_resumable(str(value), trainer.get("max_steps"))


def load_checkpoint(path: str | os.PathLike, key: str = "ckpt_path", mmap: bool = False) -> dict:
    """:func:`check_checkpoint`, then ``torch.load(..., weights_only=True)`` (nothing less safe),
    then :func:`check_finite_weights`.

    Args:
        mmap: map the tensors instead of reading them (a look at a checkpoint Lightning loads
            again afterwards costs no second copy of the weights).

    Raises:
        UsageError, DataError: as :func:`check_checkpoint`; DataError also when the archive
            does not unpickle as plain weights, holds no ``state_dict`` or a non-finite weight.
    """
    import torch

    check_checkpoint(path, key)
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, KeyError) as exc:
        lines = [ln for ln in str(exc).splitlines() if "WeightsUnpickler error" in ln] or [str(exc)]
        raise DataError(
            f"{key}={path}: cannot be loaded as plain weights: {one_line(lines[0])}"
        ) from None
    if not isinstance(checkpoint, dict) or "state_dict" not in checkpoint:
        raise DataError(
            f"{key}={path}: holds no 'state_dict' (expected a Lightning checkpoint of drope-train)"
        )
    check_finite_weights(checkpoint, f"{key}={path}")
    return checkpoint


def check_finite_weights(checkpoint: dict, where: str) -> None:
    """Refuse a checkpoint whose ``state_dict`` holds a NaN / inf weight: scoring it would give
    a full, silently wrong metrics table (a training run never writes one; a copied or damaged
    file can hold one).

    Raises:
        DataError: naming ``where``, the first such parameter and how many there are.
    """
    import torch

    state = checkpoint.get("state_dict")
    if not isinstance(state, dict):
        raise DataError(f"{where}: 'state_dict' is a {type(state).__name__}, expected a dict")
    bad = [
        name
        for name, value in state.items()
        if torch.is_tensor(value)
        and value.is_floating_point()
        and not bool(torch.isfinite(value).all())
    ]
    if bad:
        more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
        raise DataError(f"{where}: parameter {bad[0]}{more} holds NaN or inf values")


#: What Lightning's ``Trainer.fit(ckpt_path=...)`` reads from a checkpoint to resume a run.
_RESUME_KEYS = ("pytorch-lightning_version", "global_step", "epoch", "optimizer_states")


def check_resumable(path: str | os.PathLike, max_steps: int | None, key: str = "ckpt_path") -> int:
    """Check that ``path`` is a Lightning training checkpoint that ``trainer.max_steps`` can
    resume, before Lightning loads it (its own errors are tracebacks: ``KeyError:
    'pytorch-lightning_version'`` for plain weights, a silent exit 0 for a finished run asked to
    stop earlier). Returns the checkpoint's step.

    Raises:
        UsageError, DataError: as :func:`load_checkpoint`; DataError also when a key Lightning
            resumes from is missing.
        ConfigValueError: ``max_steps`` (>= 0) is below the checkpoint's step.
    """
    checkpoint = load_checkpoint(path, key, mmap=True)
    missing = [k for k in _RESUME_KEYS if k not in checkpoint]
    if missing:
        raise DataError(
            f"{key}={path}: not a Lightning training checkpoint (no {missing[0]!r}); resume only "
            "from drope-train's checkpoints, or start a new run from plain weights with init_from="
        )
    step = checkpoint["global_step"]
    if not isinstance(step, int) or isinstance(step, bool) or step < 0:
        raise DataError(f"{key}={path}: global_step is {step!r}, expected an integer >= 0")
    if max_steps is not None and 0 <= int(max_steps) < step:
        raise ConfigValueError(
            f"trainer.max_steps={max_steps} is below the step of {key}={path} ({step}): the run "
            f"would end at once without training; pass trainer.max_steps >= {step}"
        )
    return step


def init_weights(model: LightningModule, path: str | os.PathLike, key: str = "init_from") -> None:
    """Load only the weights of the checkpoint at ``path`` into ``model`` (a new run: fresh
    optimizer, schedule and step count), e.g. to fine-tune a teacher-forced policy closed-loop.

    Raises:
        UsageError, DataError: as :func:`load_checkpoint`; ConfigValueError (a usage error, as
            for ``ckpt_path=``) when the weights do not fit the model (another width, depth or
            attention variant), naming ``key=path``.
    """
    checkpoint = load_checkpoint(path, key)
    try:
        model.load_state_dict(checkpoint["state_dict"], strict=True)
    except RuntimeError as exc:
        detail = one_line(str(exc).split("\n\t", 1)[-1])[:300]
        raise ConfigValueError(
            f"{key}={path}: its weights do not fit this model ({detail}); "
            "train with the same model.net settings"
        ) from None
    log.info(
        "initialised the weights from %s=%s (step %s of that run)",
        key,
        path,
        checkpoint.get("global_step", "?"),
    )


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
    "check_checkpoint",
    "check_ckpt_path",
    "check_resume",
    "check_finite_weights",
    "check_resumable",
    "init_weights",
    "hydra_app",
    "load_checkpoint",
    "finish_loggers",
    "instantiate_group",
    "log_hyperparameters",
    "print_config",
    "scalar_metrics",
    "write_metrics",
]
