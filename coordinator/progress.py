"""Progress arithmetic shared by every command's display and status: ETA and durations."""
from __future__ import annotations

import math
import time


def eta_s(t0: float, done0: int, done: int, total: int) -> float | None:
    """Seconds left at the pace since `t0` (when `done0` was done); None before any pace is known."""
    el = time.monotonic() - t0
    if done <= done0 or el <= 0:
        return None
    return max(0.0, (total - done) * el / (done - done0))


def fmt_duration(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return "?"
    s = int(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"
