"""How much of the machine the pool delivers: the kernel alone, one run, and a study, measured
in one sitting so that the three figures share one machine state.

    python benchmarks/throughput.py [--workers 2] [--generations 40] [--runs 4]

1. `coordinator bench`: agent-steps/s of the kernel on one core (K).
2. `coordinator run` (1000 genomes) with W local workers: agent-steps/s over generations 2..G
   from timing.csv, against W x K.
3. `coordinator study` of R runs in flight (1000 genomes, G generations each) with W local
   workers: the study's agent-steps/s over its evaluation time (fingerprints included),
   against W x K.
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from run_rate import coordinator, steady

from common.model.maze import BUILTIN_MAZE  # the maze docs/PERFORMANCE.md's figures are measured in



def own_genomes_rate(run_dir: Path, size: int = 50) -> float:
    """K_run: `coordinator bench --run` (the run's own population, maze and arrangements)."""
    return float(json.loads(coordinator("bench", "--run", str(run_dir), "--json"))["agent_steps_per_s_1core"])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--generations", type=int, default=40)
    ap.add_argument("--runs", type=int, default=4, help="runs of the study, all in flight at once")
    args = ap.parse_args(argv)
    from coordinator.bench import machine

    bench = json.loads(coordinator("bench", "--json", "--seconds", "3", "--cores", str(args.workers)))
    k = bench["agent_steps_per_s_1core"]
    ideal = args.workers * k
    together = bench["agent_steps_per_s_all"]
    print(f"machine: {machine()}")
    print(f"kernel, 1 core: {k / 1e6:.2f} M agent-steps/s; {args.workers} x that: {ideal / 1e6:.2f} M/s; "
          f"{args.workers} kernels at once: {together / 1e6:.2f} M/s")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        coordinator("run", "--out", str(tmp), "--name", "one", "--generations", str(args.generations),
                    "--workers", str(args.workers), "--maze", BUILTIN_MAZE, "--quiet")
        rate = steady(tmp / "one-1")["steps_per_s"]
        print(f"one run, generations 2-{args.generations}: {rate / 1e6:.2f} M agent-steps/s = "
              f"{100 * rate / ideal:.0f} % of {args.workers} x kernel, {100 * rate / together:.0f} % of "
              f"{args.workers} kernels at once")
        own = {size: own_genomes_rate(tmp / "one-1", size) for size in (200, 50, 20, 4)}
        print(f"  the kernel alone, 1 core, on that run's last population (short episodes), items of "
              f"200 / 50 / 20 / 4 genomes: {' / '.join(f'{r / 1e6:.2f}' for r in own.values())} M/s; "
              f"the run delivers {100 * rate / (args.workers * own[50]):.0f} % of {args.workers} x the second")
        toml = tmp / "bench.toml"
        toml.write_text(f'name = "bench"\nseeds = "1-{args.runs}"\n[settings]\ngenerations = {args.generations}\n'
                        f'maze = "{BUILTIN_MAZE}"\n')
        summary = json.loads(coordinator("study", str(toml), "--out", str(tmp / "study"), "--workers",
                                         str(args.workers), "--concurrency", str(args.runs), "--quiet", "--json"))
        rate = summary["agent_steps_per_s"]
        print(f"study, {args.runs} runs in flight: {rate / 1e6:.2f} M agent-steps/s = "
              f"{100 * rate / ideal:.0f} % of {args.workers} x kernel, {100 * rate / together:.0f} % of "
              f"{args.workers} kernels at once ({summary['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
