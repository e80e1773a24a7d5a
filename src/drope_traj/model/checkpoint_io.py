"""Checkpoints in and out: ``AtomicCheckpointIO`` writes them, the checks read them.

``AtomicCheckpointIO``: a checkpoint appears under its name only complete, on any local disk.

Lightning's ``TorchCheckpointIO`` writes through an fsspec transaction: the bytes go to a
``mkstemp`` file in the *system* temporary folder, which is then ``shutil.move``d to the
checkpoint's name. When that folder is on another file system than the checkpoint (a tmpfs
``/tmp``, a scratch or network disk for the run), the move is a copy, so a stop during it leaves
a partial checkpoint under the final name (and a kill at any point leaves the temporary in
``/tmp``). Here a local checkpoint is written like a scene shard
(:func:`drope_traj.core.fileio.atomic_write_bytes`): a hidden temporary next to it, fsync,
``os.replace``; the temporary of an earlier, killed write of the same checkpoint is removed
first. Remote URLs (``s3://`` and such) keep Lightning's path.

Reading: every checkpoint an app or a benchmark loads is opened before anything else reads it
(:func:`check_checkpoint`: an unreadable one is permission denied, not "damaged"), loaded with
``weights_only=True`` only and refused when a weight is NaN or inf (:func:`load_checkpoint`);
``ckpt_path=`` (resume) also needs Lightning's keys and a step not above ``trainer.max_steps``
(:func:`check_resume`); ``init_from=`` loads the weights alone (:func:`init_weights`). Errors are
the core's usage / data errors (:mod:`drope_traj.core.errors`), naming ``key=path``.
"""

from __future__ import annotations

import glob
import io
import logging
import os
import pickle
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from lightning.fabric.utilities.cloud_io import get_filesystem
from lightning.pytorch.plugins.io import TorchCheckpointIO

from drope_traj.core.errors import ConfigValueError, DataError, UsageError, one_line
from drope_traj.core.fileio import atomic_write_bytes, temp_glob
from drope_traj.model.nonfinite import nonfinite_tensors

if TYPE_CHECKING:
    from lightning import LightningModule
    from omegaconf import DictConfig

    from drope_traj.nn.network import DRoPETraj

log = logging.getLogger(__name__)


class AtomicCheckpointIO(TorchCheckpointIO):
    """``TorchCheckpointIO`` whose local writes are atomic in the checkpoint's own folder."""

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path, storage_options: Any | None = None
    ) -> None:
        fs = get_filesystem(path)
        protocols = fs.protocol if isinstance(fs.protocol, tuple) else (fs.protocol,)
        if storage_options is not None or "file" not in protocols:
            super().save_checkpoint(checkpoint, path, storage_options)
            return
        buf = io.BytesIO()
        torch.save(checkpoint, buf)
        target = Path(fs._strip_protocol(os.fspath(path)))
        for stale in target.parent.glob(temp_glob(glob.escape(target.name))):
            stale.unlink(missing_ok=True)  # of a write of this checkpoint that was killed
        atomic_write_bytes(target, buf.getvalue())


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
    state = checkpoint.get("state_dict")
    if not isinstance(state, dict):
        raise DataError(f"{where}: 'state_dict' is a {type(state).__name__}, expected a dict")
    bad = nonfinite_tensors(state)
    if bad:
        more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
        raise DataError(f"{where}: parameter {bad[0]}{more} holds NaN or inf values")


def check_network_settings(net: DRoPETraj, checkpoint: dict[str, Any], key: str) -> None:
    """Refuse weights trained with another network setting than ``net``'s.

    The attention radii are in no weight, so a state dict loads either way and would silently
    compute something else; the anchor switches add weights, and a mismatch would fail with
    a list of missing keys instead of its cause. Checkpoints from before a setting existed
    were trained without it (no radii, no anchors).

    Raises:
        ConfigValueError: naming ``key``, the ``model.net`` key, both values and the override to
            pass.
    """
    trained = {
        **checkpoint.get("attention_radii", dict.fromkeys(net.attention_radii)),
        **{name: checkpoint.get(name, False) for name in net.anchors},
    }
    for name, value in {**net.attention_radii, **net.anchors}.items():
        if trained.get(name) != value:
            was = "null" if trained.get(name) is None else trained.get(name)
            was = str(was).lower() if isinstance(was, bool) else was
            raise ConfigValueError(
                f"{key}: the checkpoint was trained with model.net.{name}={was} but the config "
                f"has {value}; pass model.net.{name}={was}"
            )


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


__all__ = [
    "AtomicCheckpointIO",
    "check_checkpoint",
    "check_ckpt_path",
    "check_finite_weights",
    "check_network_settings",
    "check_resumable",
    "check_resume",
    "init_weights",
    "load_checkpoint",
]
