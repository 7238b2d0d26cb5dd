"""Load (or compile, once, into numba's on-disk cache) the kernels before serving work."""
from __future__ import annotations

import time

import numpy as np


def warm_kernel() -> float:
    """Run one tiny batch and one traced episode; returns the seconds it took."""

    from .evaluate import evaluate_population, trace_episode

    t0 = time.perf_counter()
    g = np.zeros((1, 360))
    evaluate_population(g, {"task1": [1], "task2": [1], "task3": [[1, 1]]})
    trace_episode(g[0])
    return time.perf_counter() - t0
