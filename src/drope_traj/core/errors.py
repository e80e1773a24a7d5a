"""The error classes and exit codes every app shares: the Hydra apps (``drope-preprocess``,
``-train``, ``-eval``, ``-generate``; :func:`drope_traj.apps.runtime.hydra_app` turns errors into
one line) and the argparse ones (``drope-womd``, ``drope-wosac``; :func:`exit_code_of`).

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

A user error prints one line ``<app>: error: <what>`` naming the key, file or path and what was
expected; ``HYDRA_FULL_ERROR=1`` prints the full traceback instead.
"""

from __future__ import annotations

import errno

EXIT_USAGE = 64
EXIT_DATA = 65
EXIT_IO = 74

#: The ``OSError`` numbers that mean the system failed a read or write (exit 74): a full disk or
#: quota, a device error, a file too large. Every other ``OSError`` (missing, permission denied,
#: read-only file system, a file where a folder belongs) is a usage error (64).
IO_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EFBIG})


def exit_code_of(err: BaseException) -> int:
    """Exit code of a caught error for the argparse apps (``drope-womd``, ``drope-wosac``), by
    the same rule as the Hydra apps' :func:`drope_traj.apps.runtime.classify`: an ``OSError`` of
    :data:`IO_ERRNOS` (disk full, device error) is I/O, any other ``OSError`` (a path that is
    missing, unreadable, read-only or of the wrong kind) and a :class:`UsageError` are usage, the
    rest (corrupt records, rollouts that do not fit) is data. A message that wraps an OS error
    (``raise ValueError(...) from err``) is classified by that error; an ``OSError`` without an
    errno (``gzip.BadGzipFile``: damaged content) is data."""
    if not isinstance(err, OSError) and isinstance(err.__cause__, OSError):
        err = err.__cause__
    if isinstance(
        err,
        UsageError | FileNotFoundError | IsADirectoryError | NotADirectoryError | PermissionError,
    ):
        return EXIT_USAGE
    if isinstance(err, OSError) and err.errno is not None:
        return EXIT_IO if err.errno in IO_ERRNOS else EXIT_USAGE
    return EXIT_DATA


class UsageError(Exception):
    """A bad config value, override or path; the message names it and what was expected."""


class DataError(Exception):
    """A damaged or inconsistent input (shard, record, checkpoint); the message names the file."""


class ConfigValueError(UsageError, ValueError):
    """An invalid config value (a ``ValueError`` too, for callers that catch those)."""


class OutputConflictError(UsageError, RuntimeError):
    """An output folder holds results of another config (a ``RuntimeError`` too)."""


__all__ = [
    "EXIT_DATA",
    "EXIT_IO",
    "EXIT_USAGE",
    "IO_ERRNOS",
    "ConfigValueError",
    "DataError",
    "OutputConflictError",
    "UsageError",
    "exit_code_of",
]
