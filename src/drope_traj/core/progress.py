"""Progress of a long step as "done/total, rate, elapsed, ETA", on a terminal and in a log file.

tqdm's bar redraws one line with carriage returns: readable on a terminal, a wall of ``\\r`` in
``make quickstart > log 2>&1``. :class:`Progress` keeps the bar on a terminal and otherwise writes
a plain log line at the first update, then at most every ``every_s`` seconds, and at the end.
:func:`progress_line` is the one format of those lines (training's callback uses it too). Below
every stage: any package may import this module, and it imports nothing of the project.
"""

from __future__ import annotations

import logging
import sys
import time
from typing import IO, Any

from tqdm import tqdm

#: Seconds between two plain progress lines (the first and the last are always written).
EVERY_S = 30.0


def clock(seconds: float) -> str:
    """``seconds`` as ``[H:]MM:SS`` (tqdm's format)."""
    return tqdm.format_interval(max(0.0, seconds))


def progress_line(
    desc: str,
    done: float,
    total: float | None,
    elapsed: float,
    unit: str = "it",
    rate_of: tuple[float, float] | None = None,
    extra: str = "",
) -> str:
    """``desc: done/total units (pct %)[, extra], rate units/s, elapsed M:SS, ETA M:SS``.

    ``unit`` is singular (``scene``): counts and rates add the "s", a rate under one per
    second reads as seconds per unit.

    ``rate_of`` is ``(count, seconds)`` for the rate and ETA when they are to be measured over
    part of the run only (training leaves out its first, slow step); by default ``done`` over
    ``elapsed``. The ETA is left out without a total or a rate, and once done.
    """
    count, seconds = rate_of if rate_of is not None else (done, elapsed)
    rate = count / seconds if seconds > 0 and count > 0 else None
    of = f"/{total:g}" if total else ""
    text = f"{desc}: {done:g}{of} {unit}s"
    if total:
        text += f" ({100 * done / total:.0f} %)"
    if extra:
        text += f", {extra}"
    if rate is not None:
        text += f", {rate:.3g} {unit}s/s" if rate >= 1 else f", {1 / rate:.3g} s/{unit}"
    text += f", elapsed {clock(elapsed)}"
    if rate is not None and total and done < total:
        text += f", ETA {clock(max(0.0, total - done) / rate)}"
    return text


def is_tty(stream: IO[Any] | None) -> bool:
    """Whether ``stream`` is an interactive terminal (a progress bar can redraw there)."""
    try:
        return bool(stream is not None and stream.isatty())
    except (AttributeError, ValueError):  # closed or replaced by a capture object
        return False


class Progress:
    """A tqdm bar on a terminal, plain log lines (:func:`progress_line`) elsewhere.

    Args:
        total: units to do (None when unknown).
        desc: what is counted, first word of each line (e.g. ``generate``).
        unit: the counted thing (``scene``, ``file``).
        log: where the plain lines go (the app's logger: the terminal and its log file).
        every_s: seconds between two plain lines.
        tty: force the bar (True) or the lines (False); by default the bar when stderr (tqdm's
            stream) is a terminal.
        disable: neither bar nor lines (callers that report themselves, tests).
    """

    def __init__(
        self,
        total: int | None,
        desc: str,
        unit: str = "it",
        log: logging.Logger | None = None,
        every_s: float = EVERY_S,
        tty: bool | None = None,
        disable: bool = False,
    ) -> None:
        self.total, self.desc, self.unit, self.every_s = total, desc, unit, every_s
        self.log = log or logging.getLogger(__name__)
        self.done = 0
        self.extra = ""
        self.disable = disable
        self._start = self._last = time.perf_counter()
        self._lines = 0
        self._written = -1  # ``done`` at the last line
        use_bar = is_tty(sys.stderr) if tty is None else tty
        self._bar = tqdm(total=total, desc=desc, unit=unit) if use_bar and not disable else None

    def update(self, n: int = 1, extra: str | None = None) -> None:
        """Count ``n`` more units done; write a line if one is due.

        ``extra`` (e.g. ``"256 scenes"``) stands beside the count from now on.
        """
        self.done += n
        if extra is not None:
            self.extra = extra
            if self._bar is not None:
                self._bar.set_postfix_str(extra, refresh=False)
        if self._bar is not None:
            self._bar.update(n)
            return
        now = time.perf_counter()
        if self._lines == 0 or now - self._last >= self.every_s or self.done == self.total:
            self._write(now)

    def line(self) -> str:
        """The current plain line."""
        elapsed = time.perf_counter() - self._start
        return progress_line(self.desc, self.done, self.total, elapsed, self.unit, extra=self.extra)

    def _write(self, now: float) -> None:
        if self.disable:
            return
        self.log.info("%s", self.line())
        self._last, self._lines, self._written = now, self._lines + 1, self.done

    def close(self) -> None:
        """End the bar, or write the last line if the one written last is not up to date."""
        if self._bar is not None:
            self._bar.close()
        elif self.done and self.done != self._written:
            self._write(time.perf_counter())

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["EVERY_S", "Progress", "clock", "is_tty", "progress_line"]
