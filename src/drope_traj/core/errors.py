"""The error classes, exit codes and the one classifier every app shares: the Hydra apps
(``drope-preprocess``, ``-train``, ``-eval``, ``-generate``;
:func:`drope_traj.apps.runtime.hydra_app` prints :func:`classify`'s line) and the argparse ones
(``drope-womd``, ``drope-wosac``; :func:`exit_code_of`).

Exit codes (sysexits.h):

* ``0``  done;
* ``64`` (``EX_USAGE``) a usage error: a bad config, override, option or key, a missing,
  unreadable (permission denied) or wrong input path (a checkpoint that does not exist or is a
  folder, a glob that matches nothing), an output path that cannot be written (read-only, or a
  file where a folder is expected), a checkpoint that does not fit the model config;
* ``65`` (``EX_DATAERR``) a data error: a corrupt or inconsistent shard, record or checkpoint,
  an input that yields no scene, a non-finite training step;
* ``74`` (``EX_IOERR``) the system failed a read or write (:data:`IO_ERRNOS`): a full disk, a
  device error; the line names the output folder;
* ``1``  anything else, i.e. a bug: the full traceback is printed.

Every stage's error subclasses :class:`UsageError` (a bad setting: ``sumo.config.ConfigError``,
``sumo.tools.SumoNotFoundError``), :class:`DataError` (a damaged input or a failed run:
``data.scene.SceneError``, ``data.writing.NoScenesError``, ``womd.tfrecord.TFRecordError``,
``model.nonfinite.NonFiniteError``) or :class:`ReadError` (a data error that may be the system's:
``data.shards.ShardError``, classified by the ``OSError`` it was raised from), keeping the builtin
base it had (a ``ValueError``, a ``RuntimeError``); an ``OSError`` is classified by its errno. So
:func:`classify` knows the project's errors by their base class alone and imports nothing of the
project.

A user error prints one line ``<app>: error: <what>`` naming the key, file or path and what was
expected; ``HYDRA_FULL_ERROR=1`` prints the full traceback instead.
"""

from __future__ import annotations

import errno
import re
import sys
from collections.abc import Sequence

EXIT_USAGE = 64
EXIT_DATA = 65
EXIT_IO = 74

#: The ``OSError`` numbers that mean the system failed a read or write (exit 74): a full disk or
#: quota, a device error, a file too large. Every other ``OSError`` (missing, permission denied,
#: read-only file system, a file where a folder belongs) is a usage error (64).
IO_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EFBIG})

#: Longest error line printed (a state-dict mismatch can list hundreds of keys).
MAX_LINE = 800

#: The ``OSError`` kinds that are usage errors whatever their errno (a path that is missing,
#: unreadable or of the wrong kind).
_USAGE_OS_ERRORS = (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError)
#: The data errors a DataLoader worker can raise whose class survives only as text.
_WORKER_DATA_ERRORS = ("ShardError", "TFRecordError", "SceneError")


class UsageError(Exception):
    """A bad config value, override or path; the message names it and what was expected."""


class DataError(Exception):
    """A damaged or inconsistent input (shard, record, checkpoint); the message names the file."""


class ReadError(DataError):
    """An input that could not be read: damaged (data), unless it was raised from an ``OSError``
    with an errno (``raise ShardError(...) from err``), which then decides: a folder never
    preprocessed or a file this user cannot read is usage, a failed read (:data:`IO_ERRNOS`) I/O."""


class ConfigValueError(UsageError, ValueError):
    """An invalid config value (a ``ValueError`` too, for callers that catch those)."""


class OutputConflictError(UsageError, RuntimeError):
    """An output folder holds results of another config (a ``RuntimeError`` too)."""


def one_line(message: str) -> str:
    """``message`` as one line: stripped lines joined by "; ", a DataLoader worker's wrapped
    traceback reduced to its last line, cut at :data:`MAX_LINE` characters."""
    lines = [ln.strip() for ln in str(message).splitlines() if ln.strip()]
    if len(lines) > 1 and "Original Traceback" in lines[1]:  # "Caught X in DataLoader worker ..."
        last = lines[-1]
        head, sep, rest = last.partition(": ")
        lines = [rest if sep and " " not in head else last]
    text = ""
    for ln in lines:
        text += (" " if text.endswith((".", ":", ";")) else "; " if text else "") + ln
    text = text or "(no message)"
    return text if len(text) <= MAX_LINE else text[: MAX_LINE - 1] + "…"


def _loaded(module: str, name: str) -> tuple[type, ...]:
    """``(module.name,)`` when ``module`` is imported, else ``()``: an error of a third-party
    library that was never imported cannot have been raised, so nothing is imported to check."""
    found = sys.modules.get(module)
    return () if found is None else (getattr(found, name),)


def _errno_code(number: int | None) -> int:
    return EXIT_IO if number in IO_ERRNOS else EXIT_USAGE


def _os_line(exc: OSError, outputs: Sequence[str]) -> str:
    where = " -> ".join(repr(str(f)) for f in (exc.filename, exc.filename2) if f is not None)
    what = exc.strerror or str(exc)
    if isinstance(exc, FileExistsError):
        what += " (expected a folder, or a path that does not exist yet)"
    elif isinstance(exc, NotADirectoryError):
        what += " (a part of the path is a file, expected a folder)"
    if where:
        return f"{where}: {what}"
    if exc.errno in IO_ERRNOS:  # e.g. ENOSPC from a write(): the OSError names no file
        named = ", ".join(outputs)
        return f"{what} (errno {exc.errno}) while writing" + (f" under {named}" if named else "")
    return one_line(str(exc))


def classify(exc: BaseException, outputs: Sequence[str] = ()) -> tuple[int, str] | None:
    """``(exit code, one line)`` for a usage, data or I/O error, None for anything else (a bug).

    By base class: a :class:`UsageError` (and Hydra's and OmegaConf's errors) is usage; a
    :class:`ReadError` raised from an ``OSError`` with an errno is classified by that errno (a
    shard folder never preprocessed, an unreadable manifest: usage; a failed read: I/O); any other
    :class:`DataError` and a protobuf ``DecodeError`` are data; an ``OSError`` is I/O for
    :data:`IO_ERRNOS`, usage otherwise. Hydra's ``InstantiationException`` takes its cause's code
    when that is data or I/O; two ``RuntimeError`` messages of torch are known (a checkpoint write
    on a full disk: I/O; a state dict that does not fit: usage), and a DataLoader worker's data
    error that arrives as text keeps its errno. ``outputs``: the folders the app writes, named in
    a "disk full" line whose ``OSError`` names no file.
    """
    instantiation = _loaded("hydra.errors", "InstantiationException")
    if isinstance(exc, instantiation) and exc.__cause__ is not None:
        inner = classify(exc.__cause__, outputs)
        if inner is not None and inner[0] != EXIT_USAGE:
            return inner  # e.g. a DataModule that found a broken manifest while being built
    config_errors = _loaded("hydra.errors", "HydraException") + _loaded(
        "omegaconf.errors", "OmegaConfBaseException"
    )
    if isinstance(exc, (UsageError, *config_errors)):
        return EXIT_USAGE, one_line(exc)
    cause = exc.__cause__
    if isinstance(exc, ReadError) and isinstance(cause, OSError) and cause.errno is not None:
        return _errno_code(cause.errno), one_line(exc)
    if isinstance(exc, (DataError, *_loaded("google.protobuf.message", "DecodeError"))):
        return EXIT_DATA, one_line(exc)
    if isinstance(exc, OSError):
        return _errno_code(exc.errno), _os_line(exc, outputs)
    text = str(exc)
    if isinstance(exc, RuntimeError) and "file write failed" in text:  # torch.save on a full disk
        named = ", ".join(outputs)
        return (
            EXIT_IO,
            f"writing a checkpoint failed (disk full?) under {named or 'the output folder'}: "
            + one_line(text),
        )
    if isinstance(exc, RuntimeError) and text.startswith("Error(s) in loading state_dict"):
        return EXIT_USAGE, (
            "the checkpoint does not fit the model config (pass the experiment/model overrides "
            "it was trained with): " + one_line(text)
        )
    if "Original Traceback" in text:  # a DataLoader worker's error of a kind classified above
        last = [ln.strip() for ln in text.splitlines() if ln.strip()][-1]
        if last.split(":", 1)[0].endswith(_WORKER_DATA_ERRORS):
            # the worker's OSError survives only as text: "[Errno 13] Permission denied: ..."
            found = re.search(r"\[Errno (\d+)\]", last)
            if found is None:
                return EXIT_DATA, one_line(text)
            return _errno_code(int(found[1])), one_line(text)
    return None


def exit_code_of(err: BaseException) -> int:
    """Exit code of a caught error for the argparse apps (``drope-womd``, ``drope-wosac``):
    :func:`classify`'s code, with the rules of their own. A message that wraps an OS error
    (``raise ValueError(...) from err``) is classified by that error; a path that is missing,
    unreadable or of the wrong kind (``FileNotFoundError``, ``PermissionError``, ...) is usage
    whatever its errno; an ``OSError`` without an errno (``gzip.BadGzipFile``: damaged content)
    is data; what :func:`classify` does not know is data too. So an ``OSError`` of
    :data:`IO_ERRNOS` (disk full, device error) is I/O, any other ``OSError`` and a
    :class:`UsageError` are usage, the rest (corrupt records, rollouts that do not fit) is data."""
    if not isinstance(err, OSError) and isinstance(err.__cause__, OSError):
        err = err.__cause__
    if isinstance(err, _USAGE_OS_ERRORS):
        return EXIT_USAGE
    if isinstance(err, OSError) and err.errno is None:
        return EXIT_DATA
    found = classify(err)
    return EXIT_DATA if found is None else found[0]


__all__ = [
    "EXIT_DATA",
    "EXIT_IO",
    "EXIT_USAGE",
    "IO_ERRNOS",
    "MAX_LINE",
    "ConfigValueError",
    "DataError",
    "OutputConflictError",
    "ReadError",
    "UsageError",
    "classify",
    "exit_code_of",
    "one_line",
]
