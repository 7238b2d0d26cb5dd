"""Operations helpers shared by the coordinator and the workers: a limiter for what a peer can
cause at will (log lines, events), the periodic "still waiting" warning, a blocking call on a
helper thread, and the files a run writes for people (events.jsonl, CSV tables).  Nothing here
changes a result."""
from __future__ import annotations

import csv
import json
import logging
import threading
import time
from pathlib import Path

MAX_PROCESSES = 4096  # worker processes one coordinator (PoolSettings.workers) or one worker (--jobs) starts
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")  # --log-level of the coordinator and the worker


class Limiter:
    """Lets one of each kind through at most once per `every_s` seconds and counts, per kind,
    the ones it held back meanwhile."""

    def __init__(self, every_s: float, clock=time.monotonic):
        self.every_s, self.clock = every_s, clock
        self.last: dict[str, float] = {}
        self.held: dict[str, int] = {}

    def __call__(self, kind: str = "") -> int:
        """0 if this one is held back; else how many it stands for (itself and those held back
        since the last one let through)."""
        now = self.clock()
        n = self.held.get(kind, 0) + 1
        last = self.last.get(kind)
        if last is not None and now - last < self.every_s:
            self.held[kind] = n
            return 0
        self.last[kind], self.held[kind] = now, 0
        return n


class Bucket:
    """A token bucket: `take()` is True at most `burst` times at once and `rate` times a second
    after that."""

    def __init__(self, rate: float, burst: float, clock=time.monotonic):
        self.rate, self.burst, self.clock = float(rate), float(burst), clock
        self.tokens, self.t = float(burst), clock()

    def take(self) -> bool:
        now = self.clock()
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


class ThrottledLog:
    """Log lines through one Limiter: at most one per `every_s` seconds, whatever its text, each
    saying how many were held back since the last."""

    def __init__(self, logger: logging.Logger, every_s: float, clock=time.monotonic):
        self.logger = logger
        self.limit = Limiter(every_s, clock)

    def __call__(self, level: int, fmt: str, *args) -> bool:
        n = self.limit()
        if n:
            more = f" ({n - 1} more like it since the last)" if n > 1 else ""
            self.logger.log(level, fmt + more, *args)
        return bool(n)


class StillWaiting:
    """`warn(waited_s)` once `after_s` seconds have passed since something was last heard
    (`heard`), and again every `every_s` (default `after_s`) while the silence lasts.  Call
    `check()` from a loop, or `start()` a thread that checks every second.  after_s 0: never."""

    def __init__(self, warn, after_s: float, every_s: float | None = None, since: float | None = None,
                 clock=time.monotonic):
        self.warn, self.after_s, self.clock = warn, after_s, clock
        self.every_s = after_s if every_s is None else every_s
        self.since = clock() if since is None else since
        self.warned: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def heard(self, at: float | None = None) -> None:
        """Something came (at `at`, default now; an earlier time than the last changes nothing)."""
        self.since = max(self.since, self.clock() if at is None else at)

    def check(self) -> bool:
        """Warn if it is time; True if it warned."""
        if self.after_s <= 0:
            return False
        now = self.clock()
        if now - self.since < self.after_s or (self.warned is not None and now - self.warned < self.every_s):
            return False
        self.warned = now
        self.warn(now - self.since)
        return True

    def start(self, name: str = "still-waiting") -> "StillWaiting":
        if self.after_s > 0 and self._thread is None:
            self._thread = threading.Thread(target=self._run, daemon=True, name=name)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def _run(self) -> None:
        while not self._stop.wait(min(1.0, self.after_s, self.every_s)):
            self.check()


class Call:
    """`fn()` on a daemon thread, its value or exception kept for the caller, who waits with a
    timeout (so that it can give up, or let signal handlers run between waits)."""

    def __init__(self, fn, name: str):
        self.value = None
        self.error: BaseException | None = None
        self._done = threading.Event()
        self._fn = fn
        threading.Thread(target=self._run, daemon=True, name=name).start()

    def _run(self) -> None:
        try:
            self.value = self._fn()
        except BaseException as exc:
            self.error = exc
        finally:
            self._done.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Whether the call has ended (within `timeout`)."""
        return self._done.wait(timeout)

    def result(self):
        """The call's value, or its exception raised here."""
        if self.error is not None:
            raise self.error
        return self.value


def append_event(path: Path, kind: str, **fields) -> None:
    """One line of an events file (events.jsonl): the wall-clock time, the event and its fields."""
    rec = {"time": round(time.time(), 3), "event": kind, **fields}
    with open(path, "a") as fh:
        fh.write(json.dumps(rec, default=str) + "\n")


def write_csv(path: Path, header, rows) -> None:
    """A table: its header, then its rows."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
