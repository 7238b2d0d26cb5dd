"""A newcomer's first start: from `coordinator run` with an empty kernel cache to the first
generation's line, and the paper-scale run whole after it (docs/PERFORMANCE.md).

    python benchmarks/first_start.py [--generations 1500] [--rev REV]

The kernel cache is a fresh directory (NUMBA_CACHE_DIR), so numba compiles the kernel as on a
new machine; the run is `coordinator run` with its defaults (1000 genomes, the default maze, a
local worker on every core), its progress as JSON lines.  --rev runs a git revision's code
instead of the working tree (`git archive`), for a before-and-after.  Prints the seconds to the
first generation's line and to the run's end, and the history's digest.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from kernel_ab import revision

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--generations", type=int, default=1500)
    ap.add_argument("--rev", help="a git revision to run instead of the working tree")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="first-start-") as tmp:
        tmp = Path(tmp)
        root = revision(tmp / "tree", a.rev, ("common", "coordinator", "worker")) if a.rev else ROOT
        env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "cache"), PYTHONPATH=str(root))
        t0 = time.monotonic()
        p = subprocess.Popen([sys.executable, "-m", "coordinator", "run", "--generations", str(a.generations),
                              "--out", str(tmp / "runs"), "--jsonl"], cwd=root, env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL, text=True)
        first = None
        for line in p.stdout:
            if first is None and '"generation"' in line:
                first = time.monotonic() - t0
        code = p.wait()
        end = time.monotonic() - t0
        if code != 0 or first is None:
            sys.exit(f"coordinator run failed ({code})")
        digest = hashlib.sha256((tmp / "runs" / "tmaze-1" / "history.csv").read_bytes()).hexdigest()[:12]
    print(f"{a.rev or 'working tree'}: first generation's line {first:.1f} s after the start (empty kernel cache), "
          f"{a.generations} generations in {end:.1f} s; history {digest}")


if __name__ == "__main__":
    main()
