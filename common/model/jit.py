"""numba's `njit`, with the vector width chosen from this machine before anything compiles.

LLVM prefers 256-bit vectors even where the CPU has AVX-512; the kernel's straight-line network
step runs about a quarter faster with 512-bit vectors.  So, where the host CPU has AVX-512F and
the user has not set NUMBA_CPU_FEATURES, the host's features plus "-prefer-256-bit" are given to
numba.  Each machine decides for itself (numba's cache is keyed by CPU and features), so a
worker on another CPU compiles for its own.  `simd_bits()` says which width was chosen.
"""
from __future__ import annotations

import os
import sys

_PREFER_512 = "-prefer-256-bit"


def _choose() -> None:
    if "NUMBA_CPU_FEATURES" in os.environ or "numba" in sys.modules:
        return  # the user's choice, or too late: numba has read its configuration
    import llvmlite.binding as ll

    features = ll.get_host_cpu_features()
    if features.get("avx512f"):
        os.environ["NUMBA_CPU_FEATURES"] = features.flatten() + "," + _PREFER_512


_choose()

from numba import njit  # noqa: E402  (after the choice above)


def simd_bits() -> int:
    """The vector width the kernel is compiled for: 512 or 256 (or less, on older CPUs)."""
    from numba.core import config

    feats = config.CPU_FEATURES or ""
    return 512 if "+avx512f" in feats and _PREFER_512 in feats else 256


__all__ = ["njit", "simd_bits"]
