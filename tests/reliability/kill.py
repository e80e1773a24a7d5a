"""SIGKILL a writer after a given number of bytes written to files (issue 15 item 9).

``run_killed(fn, budget)`` forks; the child counts every byte it writes through ``open`` /
``io.open`` file objects opened for writing (what ``atomic_write_bytes``, ``TFRecordWriter``,
``Path.write_text`` and fsspec's local files, i.e. Lightning's checkpoint writer, go through)
and, once ``budget`` bytes are reached, writes the part of that write that fits, flushes it to
the file, and sends SIGKILL to itself: a kill at a random moment *inside* a write, with the
partial data on disk. ``budget=None`` runs to the end and reports the size of every write.
"""

from __future__ import annotations

import builtins
import io
import json
import os
import signal
import traceback
from collections.abc import Callable


class _Budget:
    def __init__(self, limit: int | None) -> None:
        self.limit, self.total, self.sizes = limit, 0, []


class _Counted:
    """A file object whose ``write`` counts bytes and kills the process at the budget."""

    def __init__(self, f, budget: _Budget) -> None:
        self._f, self._budget = f, budget

    def write(self, data):
        text = isinstance(data, str)
        size = len(data.encode()) if text else memoryview(data).nbytes
        b = self._budget
        if b.limit is not None and b.total + size >= b.limit:
            left = b.limit - b.total
            if left > 0:
                if text:
                    self._f.write(data.encode()[:left].decode(errors="ignore"))
                else:
                    self._f.write(bytes(memoryview(data).cast("B")[:left]))
            self._f.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        b.total += size
        b.sizes.append(size)
        return self._f.write(data)

    def __enter__(self):
        self._f.__enter__()
        return self

    def __exit__(self, *exc):
        return self._f.__exit__(*exc)

    def __iter__(self):
        return iter(self._f)

    def __getattr__(self, name):
        return getattr(self._f, name)


def _install(budget: _Budget) -> None:
    real = builtins.open

    def counted_open(file, mode="r", *args, **kwargs):
        f = real(file, mode, *args, **kwargs)
        if any(c in mode for c in "wxa+"):
            return _Counted(f, budget)
        return f

    builtins.open = counted_open
    io.open = counted_open


def run_killed(fn: Callable[[], object], budget: int | None) -> tuple[str, list[int]]:
    """Run ``fn`` in a forked child killed after ``budget`` written bytes.

    Returns:
        ``("killed", [])`` or ``("done", the size of every write, in order)``.

    Raises:
        AssertionError: the child failed otherwise (its traceback is on stderr).
    """
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: never returns into pytest
        code = 1
        try:
            os.close(r)
            budget_ = _Budget(budget)
            _install(budget_)
            fn()
            os.write(w, json.dumps(budget_.sizes).encode())
            code = 0
        except BaseException:  # noqa: BLE001 - reported through the exit code
            traceback.print_exc()
        finally:
            os._exit(code)
    os.close(w)
    with os.fdopen(r, "rb") as fh:
        report = fh.read()
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL:
        return "killed", []
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, (
        f"writer child failed (status {status})"
    )
    return "done", json.loads(report)
