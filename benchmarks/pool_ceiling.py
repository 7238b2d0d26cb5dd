"""What a run's pool delivers against what the machine computes in one process, and the fixed
cost of a generation (docs/PERFORMANCE.md, issue 35).

    python benchmarks/pool_ceiling.py [--generations 60] [--fixed 300] [-- RUN FLAGS]

1. `coordinator run` (1000 genomes, the default maze, its local worker on every core, and RUN
   FLAGS) for --generations: its agent-steps/s over generations 2..G (timing.csv, history.csv),
   against `coordinator bench --run RUN_DIR --cores N` (the kernel on all cores of one process on
   that run's own last population, in items of 50 genomes taken by whichever thread is free);
2. the same with `--t-max 5` for --fixed generations (each episode at most 5 steps, so the kernel
   is a few milliseconds of a generation): the median wall time of generations 2..G, what a
   generation costs besides computing.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
from pathlib import Path

from run_rate import coordinator, steady



def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--generations", type=int, default=60)
    ap.add_argument("--fixed", type=int, default=300, help="generations of the --t-max 5 run (0: none)")
    ap.add_argument("flags", nargs="*", help="more flags of `coordinator run` (after --)")
    a = ap.parse_args(argv)
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory(prefix="pool-ceiling-") as tmp:
        coordinator("run", "--generations", str(a.generations), "--out", f"{tmp}/a", "--quiet", *a.flags)
        run = Path(tmp) / "a" / "tmaze-1"
        r = steady(run)
        ceiling = json.loads(coordinator("bench", "--run", str(run), "--cores", str(cores), "--json"))
        top = ceiling["agent_steps_per_s_all"]
        print(f"run, generations 2-{a.generations}: {r['steps_per_s'] / 1e6:.2f} M agent-steps/s; the kernel on "
              f"{cores} cores of one process on its last population: {top / 1e6:.2f} M "
              f"(1 core {ceiling['agent_steps_per_s_1core'] / 1e6:.2f} M): {r['steps_per_s'] / top:.2f} of it; "
              f"items per generation, median {statistics.median(int(x['items']) for x in r['rows'])}")
        if a.fixed:
            coordinator("run", "--generations", str(a.fixed), "--t-max", "5", "--out", f"{tmp}/b", "--quiet", *a.flags)
            rows = steady(Path(tmp) / "b" / "tmaze-1")["rows"]
            print(f"the fixed cost of a generation (--t-max 5, generations 2-{a.fixed}): median "
                  f"{1000 * statistics.median(float(x['wall_s']) for x in rows):.1f} ms, "
                  f"{statistics.median(int(x['items']) for x in rows)} items")


if __name__ == "__main__":
    main()
