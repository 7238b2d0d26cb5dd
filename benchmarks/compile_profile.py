"""Where a first start's time goes: the kernel compiled in a fresh cache, numba's passes timed.

    python benchmarks/compile_profile.py

Compiles the kernel as a worker's warm-up does (`common.model.warmup.warm_kernel`) in an empty
NUMBA_CACHE_DIR, then prints the seconds of the warm-up and the CPU time of this process, the
number of compiled specialisations of the core `_run` (one is the design: docs/MODEL.md section
11) and, per specialisation, numba's pipeline time and its six longest passes.
"""
from __future__ import annotations

import os
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> None:
    os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="compile-profile-")  # before numba loads
    from common.model import kernel
    from common.model.warmup import warm_kernel

    t0 = time.perf_counter()
    warm_kernel()
    wall = time.perf_counter() - t0
    ru = resource.getrusage(resource.RUSAGE_SELF)
    print(f"warm-up {wall:.1f} s, CPU {ru.ru_utime + ru.ru_stime:.1f} s; specialisations of _run: "
          f"{len(kernel._run.signatures)}")
    for cres in kernel._run.overloads.values():
        for pipeline, passes in cres.metadata.get("pipeline_times", {}).items():
            total = sum(v.init + v.run + v.finalize for v in passes.values())
            top = sorted(passes.items(), key=lambda kv: -kv[1].run)[:6]
            print(f"  {pipeline} {total:.1f} s: " + ", ".join(f"{k.split('_', 1)[1]} {v.run:.1f} s" for k, v in top))


if __name__ == "__main__":
    main()
