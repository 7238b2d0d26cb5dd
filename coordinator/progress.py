"""The one progress display of runs, studies and sweeps, and the arithmetic it and `status` share
(ETA, durations).  Each command only formats its own lines; `Progress` decides when and how they
reach the terminal or the log."""
from __future__ import annotations

import math
import os
import sys
import time
from typing import Callable, TextIO


def eta_s(t0: float, done0: int, done: int, total: int, now: float | None = None) -> float | None:
    """Seconds left at the pace since `t0` (when `done0` was done); None before any pace is known."""
    el = (time.monotonic() if now is None else now) - t0
    if done <= done0 or el <= 0:
        return None
    return max(0.0, (total - done) * el / (done - done0))


def fmt_duration(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return "?"
    s = int(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class Progress:
    """A block of progress lines on a stream (stderr by default), or nothing with `quiet`.

    On a terminal the block is redrawn in place at most every `tty_s` seconds: the cursor rests at
    the end of the block's last line, so one line is redrawn after a carriage return and several
    after moving the cursor up to the first of them; a shorter block clears what is left of a
    longer one.  Elsewhere (a log, a pipe) the block is printed as one line, several lines joined
    by `sep`, at most every `plain_s` seconds (`math.inf`: only when forced or final).  The
    interval counts from the display's creation.

    `show(lines, force=True)` shows the block whatever the interval; `show(lines, final=True)`
    also ends it: on a terminal the next block starts on the line below.  `close()` ends the
    terminal's block, if one is drawn.  `clock` and `tty` can be injected (tests)."""

    def __init__(self, quiet: bool = False, tty_s: float = 0.0, plain_s: float = 30.0,
                 stream: TextIO | None = None, tty: bool | None = None,
                 clock: Callable[[], float] = time.monotonic, sep: str = " | "):
        self.quiet = quiet
        self.stream = sys.stderr if stream is None else stream
        self.tty = _isatty(self.stream) if tty is None else tty
        self.interval = tty_s if self.tty else plain_s
        self.clock, self.sep = clock, sep
        self.last = clock()
        self.drawn = 0  # lines of the terminal block on screen

    def due(self, force: bool = False) -> bool:
        """Whether `show` would show a block now: callers may skip formatting one otherwise."""
        return not self.quiet and (force or self.clock() - self.last >= self.interval)

    def show(self, lines: list[str], final: bool = False, force: bool = False) -> bool:
        """Show `lines` if due (always when `final` or `force`); whether they were shown."""
        if not self.due(final or force):
            return False
        self.last = self.clock()
        if self.tty:
            self._draw(lines)
            if final:
                self._end()
        elif lines:
            self._write(self.sep.join(lines) + "\n")
        return True

    def close(self) -> None:
        if self.tty and not self.quiet:
            self._end()

    def _draw(self, lines: list[str]) -> None:
        width = _columns(self.stream)
        if width:  # a wrapped line would break the cursor arithmetic
            lines = [line[:width - 1] for line in lines]
        up = "" if not self.drawn else "\r" if self.drawn == 1 else f"\x1b[{self.drawn - 1}F"
        text = "\n".join(line + "\x1b[K" for line in lines)
        if len(lines) < self.drawn:
            text += "\x1b[J"
        self._write(up + text)
        self.drawn = len(lines)

    def _end(self) -> None:
        if self.drawn:
            self._write("\n")
            self.drawn = 0

    def _write(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()


def _isatty(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def _columns(stream) -> int | None:
    try:
        return os.get_terminal_size(stream.fileno()).columns or None
    except (AttributeError, OSError, ValueError):
        return None
