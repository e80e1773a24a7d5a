"""Atomic file writes, the one home of the tmp-file + ``os.replace`` pattern.

Every output the project writes (shards, markers, manifests, checkpoints, caches, benchmark
tables, submissions) goes through these, so a crash or a kill mid-write leaves either the old file
or the new one, never half of one. Below every stage: any package may import this module.
"""

from __future__ import annotations

import csv
import io
import json
import os
import secrets
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any


def temp_name(path: Path) -> Path:
    """A fresh hidden name next to ``path`` (``.<name>.<random>.tmp``) for an atomic write."""
    path = Path(path)
    return path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")


def temp_glob(name: str = "*") -> str:
    """The glob of the :func:`temp_name` temporaries of files matching ``name`` (a glob itself).

    A write that was killed leaves its temporary; a writer that knows it is the only one removes
    ``folder.glob(temp_glob(...))`` before it starts again.
    """
    return f".{name}.*.tmp"


class AtomicFile:
    """A binary file that appears under its name only complete, for writers that stream.

    Bytes go to a :func:`temp_name` temporary next to ``path``, opened with ``open(..., "xb")``
    rather than ``mkstemp`` so that the result gets ordinary permissions (0666 minus the umask,
    e.g. 0644), not mkstemp's 0600. :meth:`commit` fsyncs it and moves it over the target with
    ``os.replace``; :meth:`abort` (or leaving the ``with`` block by an exception) deletes it and
    leaves any previous file untouched. The folder must exist.

    Example:
        >>> with AtomicFile("out.tar") as fh:  # doctest: +SKIP
        ...     fh.write(data)
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.tmp = temp_name(self.path)
        # a name clash raises here, before anything could unlink the other writer's file
        self.file = open(self.tmp, "xb")  # noqa: SIM115 - closed by finish() / abort()

    def finish(self) -> None:
        """Flush, fsync and close the temporary (no rename yet; :meth:`commit` does it)."""
        if not self.file.closed:
            self.file.flush()
            os.fsync(self.file.fileno())
            self.file.close()

    def commit(self, path: Path | str | None = None) -> Path:
        """Finish and rename the temporary onto ``path`` (default: the path it was opened for).

        ``path`` must lie in the same folder (a rename, not a copy); a writer whose final names
        are known only at the end (numbered shards) passes them here.
        """
        target = self.path if path is None else Path(path)
        try:
            self.finish()
            os.replace(self.tmp, target)
        except BaseException:
            self.abort()
            raise
        return target

    def abort(self) -> None:
        """Drop everything written; the target is left as it was.

        The temporary is unlinked even when closing fails: closing flushes the buffer, and on a
        full disk that flush fails again, which must not leave the temporary behind.
        """
        try:
            self.file.close()
        except OSError:
            pass  # the write already failed; its error is the one the caller reports
        finally:
            self.tmp.unlink(missing_ok=True)

    def __enter__(self):  # -> the binary file object
        return self.file

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Write ``data`` to ``path`` (its folder created) through an :class:`AtomicFile`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with AtomicFile(path) as fh:
        fh.write(data)


def atomic_write_text(path: Path | str, text: str) -> None:
    """:func:`atomic_write_bytes` of UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"))


def write_csv(
    path: Path | str, rows: Iterable[Mapping[str, Any]], fieldnames: Sequence[str]
) -> None:
    """Rows as CSV with a header (the ``csv`` module's dialect), written atomically."""
    buf = io.StringIO(newline="")
    writer = csv.DictWriter(buf, fieldnames=list(fieldnames))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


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
