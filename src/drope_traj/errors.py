"""The error classes and exit codes every app shares: the Hydra apps (``drope-preprocess``,
``-train``, ``-eval``, ``-generate``; :func:`drope_traj.hydra_utils.hydra_app` turns errors into one
line) and the argparse ones (``drope-womd``, ``drope-wosac``; :func:`exit_code_of`).

Exit codes (sysexits.h):

* ``0``  done;
* ``64`` (``EX_USAGE``) a usage error: a bad config, override or key, a missing or wrong input
  path (a checkpoint that does not exist or is a folder), an output path that cannot be
  written (read-only, or a file where a folder is expected);
* ``65`` (``EX_DATAERR``) a data error: a corrupt or inconsistent shard, record or checkpoint,
  an input that yields no scene, a non-finite training step;
* ``74`` (``EX_IOERR``) the system failed a read or write: a full disk, a device error;
* ``1``  anything else, i.e. a bug: the full traceback is printed.

A user error prints one line ``<app>: error: <what>`` naming the key, file or path and what was
expected; ``HYDRA_FULL_ERROR=1`` prints the full traceback instead.
"""

from __future__ import annotations

EXIT_USAGE = 64
EXIT_DATA = 65
EXIT_IO = 74


def exit_code_of(err: BaseException) -> int:
    """Exit code of a caught error for the argparse apps (``drope-womd``, ``drope-wosac``):
    a path that is missing or of the wrong kind is usage, another OS failure is I/O, the rest
    (corrupt records, rollouts that do not fit) is data. A message that wraps an OS error (``raise
    ValueError(...) from err``) is classified by that error."""
    if not isinstance(err, OSError) and isinstance(err.__cause__, OSError):
        err = err.__cause__
    if isinstance(
        err,
        UsageError | FileNotFoundError | IsADirectoryError | NotADirectoryError | PermissionError,
    ):
        return EXIT_USAGE
    if isinstance(err, OSError):
        return EXIT_IO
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
    "ConfigValueError",
    "DataError",
    "OutputConflictError",
    "UsageError",
    "exit_code_of",
]
