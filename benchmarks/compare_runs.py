"""Whether the runs two directories share are the same runs: history.csv byte for byte, and every
fingerprint array both hold equal (NaN where both are NaN: a kept run's arrays are padded so).

    python benchmarks/compare_runs.py studies/default-30/runs docs/study/reconstruction-full/runs

Prints one line per run both have and the count that differ; exit 1 if any does.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def same_run(a: Path, b: Path) -> tuple[bool, str]:
    if (a / "history.csv").read_bytes() != (b / "history.csv").read_bytes():
        return False, "history.csv differs"
    fa, fb = a / "fingerprints.npz", b / "fingerprints.npz"
    if not (fa.exists() and fb.exists()):
        return True, "history.csv identical (fingerprints: not in both)"
    with np.load(fa) as x, np.load(fb) as y:
        keys = sorted(set(x.files) & set(y.files))
        bad = [k for k in keys if x[k].shape != y[k].shape
               or not np.array_equal(x[k], y[k], equal_nan=x[k].dtype.kind == "f")]
    if bad:
        return False, f"fingerprints differ: {', '.join(bad)}"
    return True, f"history.csv and {len(keys)} fingerprint arrays identical"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    args = ap.parse_args(argv)
    names = sorted({p.name for p in args.a.iterdir() if (p / "history.csv").exists()}
                   & {p.name for p in args.b.iterdir() if (p / "history.csv").exists()})
    differ = 0
    for name in names:
        ok, what = same_run(args.a / name, args.b / name)
        differ += not ok
        print(f"{name}: {what}")
    print(f"{len(names)} runs in both, {differ} differ")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
