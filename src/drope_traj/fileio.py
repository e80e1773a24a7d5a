"""Atomic file writes, the one home of the tmp-file + ``os.replace`` pattern.

Every output the project writes (shards, markers, manifests, checkpoints, caches, benchmark
tables, submissions) goes through these, so a crash or a kill mid-write leaves either the old file
or the new one, never half of one. Below every stage: any package may import this module.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any


def temp_name(path: Path) -> Path:
    """A fresh hidden name next to ``path`` (``.<name>.<random>.tmp``) for an atomic write."""
    path = Path(path)
    return path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``.

    The temporary file is created with ``open(..., "xb")`` rather than ``mkstemp`` so that the
    result gets ordinary permissions (0666 minus the umask, e.g. 0644), not mkstemp's 0600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(path)
    fh = open(tmp, "xb")  # noqa: SIM115 - outside the try: a name clash must not unlink the other file
    try:
        with fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path | str, text: str) -> None:
    """:func:`atomic_write_bytes` of UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(
    path: Path | str,
    obj: Any,
    indent: int | None = 1,
    sort_keys: bool = True,
    allow_nan: bool = True,
) -> None:
    """JSON with a trailing newline, written atomically; ``allow_nan=False`` refuses NaN / inf
    (strict JSON)."""
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, allow_nan=allow_nan) + "\n"
    atomic_write_text(path, text)
