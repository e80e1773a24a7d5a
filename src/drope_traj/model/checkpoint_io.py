"""``AtomicCheckpointIO``: a checkpoint appears under its name only complete, on any local disk.

Lightning's ``TorchCheckpointIO`` writes through an fsspec transaction: the bytes go to a
``mkstemp`` file in the *system* temporary folder, which is then ``shutil.move``d to the
checkpoint's name. When that folder is on another file system than the checkpoint (a tmpfs
``/tmp``, a scratch or network disk for the run), the move is a copy, so a stop during it leaves
a partial checkpoint under the final name (and a kill at any point leaves the temporary in
``/tmp``). Here a local checkpoint is written like a scene shard
(:func:`drope_traj.core.fileio.atomic_write_bytes`): a hidden temporary next to it, fsync,
``os.replace``; the temporary of an earlier, killed write of the same checkpoint is removed
first. Remote URLs (``s3://`` and such) keep Lightning's path.
"""

from __future__ import annotations

import glob
import io
import os
from pathlib import Path
from typing import Any

import torch
from lightning.fabric.utilities.cloud_io import get_filesystem
from lightning.pytorch.plugins.io import TorchCheckpointIO

from drope_traj.core.fileio import atomic_write_bytes, temp_glob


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
