"""Whole runs of two versions of the code, alternating, so that a machine that speeds up or slows
down during the measurement weighs on both alike (docs/PERFORMANCE.md).

    python benchmarks/run_ab.py --rev f0b0cec [--rev HEAD~3 ...] [--rounds 3] [--generations 60] [--maze NAME] [-- FLAGS]

Each version (`--rev REV`: that commit's packages, exported with `git archive`; the working
tree is always measured too, as "working tree") runs `coordinator run` with its local workers
in the built-in maze (or --maze's; defaults otherwise, seed 1), once per round, versions in turn, after a
3-generation run of each that is not counted (numba compiles the kernel once per tree); printed:
each version's median wall time and agent-steps/s over generations 2..G from its timing.csv,
and whether every version's history is the same.
"""
from __future__ import annotations

import argparse
import hashlib
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from kernel_ab import revision, working_tree
from run_rate import steady

from common.model.maze import BUILTIN_MAZE  # the maze docs/PERFORMANCE.md's figures are measured in

PACKAGES = ("common", "coordinator", "worker")  # a run's code: the local workers run their tree's too


def one_run(root: Path, out: Path, generations: int, maze: str = BUILTIN_MAZE, flags=()) -> tuple[float, float, str]:
    """(wall s of generations 2..G, agent-steps/s over them, digest of history.csv)."""
    subprocess.run([sys.executable, "-m", "coordinator", "run", "--generations", str(generations), "--maze",
                    maze, "--out", str(out), "--quiet", *flags], cwd=root, check=True, capture_output=True)
    run = out / "tmaze-1"
    r = steady(run)
    return r["wall_s"], r["steps_per_s"], hashlib.sha256((run / "history.csv").read_bytes()).hexdigest()[:12]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rev", action="append", default=[], help="a commit to measure beside the working tree")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--generations", type=int, default=60)
    ap.add_argument("--maze", default=BUILTIN_MAZE, help=f"the runs' maze (default {BUILTIN_MAZE})")
    ap.add_argument("flags", nargs="*", help="more flags of `coordinator run` for every version (after --)")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="run-ab-") as tmp:
        tmp = Path(tmp)
        trees = {"working tree": working_tree(tmp / "wt", PACKAGES)}
        for k, rev in enumerate(a.rev):
            trees[rev] = revision(tmp / f"rev{k}", rev, PACKAGES)
        for name, root in trees.items():  # a first run each, not counted: it compiles the kernel for its tree
            one_run(root, tmp / f"warm-{abs(hash(name))}", 3, a.maze)
        got: dict[str, list] = {name: [] for name in trees}
        for r in range(a.rounds):
            for name, root in trees.items():
                got[name].append(one_run(root, tmp / f"out-{r}-{len(got[name])}-{abs(hash(name))}", a.generations,
                                         a.maze, a.flags))
        print(f"{a.rounds} alternating rounds of `coordinator run --generations {a.generations} --maze {a.maze}"
              f"{''.join(' ' + f for f in a.flags)}`,"
              f" generations 2-{a.generations}; medians:")
        for name, runs in got.items():
            print(f"  {name}: {statistics.median(w for w, _, _ in runs):.2f} s, "
                  f"{statistics.median(s for _, s, _ in runs) / 1e6:.2f} M agent-steps/s "
                  f"(rates {', '.join(f'{s / 1e6:.2f}' for _, s, _ in runs)})")
        base = statistics.median(w for w, _, _ in got["working tree"])
        for name, runs in got.items():
            if name != "working tree":
                print(f"  working tree / {name}: {base / statistics.median(w for w, _, _ in runs):.3f} of its wall time")
        digests = {d for runs in got.values() for _, _, d in runs}
        print("  histories: " + ("all identical" if len(digests) == 1 else f"{len(digests)} different"))


if __name__ == "__main__":
    main()
