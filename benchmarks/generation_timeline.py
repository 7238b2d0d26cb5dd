"""What one generation of a run is made of: the time between generations, the batch's wall
time, how busy the workers are inside it, and their compute rate, from a timeline of the
queue's leases and results (docs/PERFORMANCE.md, "The whole run").

    python benchmarks/generation_timeline.py [--workers 2] [--generations 12] [--population 1000]

Runs a GA in this process with local workers; the figures are medians over generations 3..G.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--generations", type=int, default=12)
    ap.add_argument("--population", type=int, default=1000)
    args = ap.parse_args(argv)

    from coordinator.ga import run as garun
    from coordinator.pool.queue import WorkQueue
    from coordinator.pool.session import PoolSettings, Transport
    from common.model.maze import BUILTIN_MAZE  # the maze docs/PERFORMANCE.md's figures are measured in
    from coordinator.spec import RunSpec

    marks: list[tuple[str, float]] = []  # ("submit" | "finish", time)
    computed: list[tuple[float, float, int]] = []  # (time, worker-reported seconds, agent-steps)
    real_result, real_submit, real_finish = WorkQueue.result, garun.GARun.submit, garun.GARun.finish

    def result(self, res, now):
        ok = real_result(self, res, now)
        if ok:
            computed.append((time.monotonic(), float(res.elapsed_s), int(res.agent_steps)))
        return ok

    def submit(self, client):
        marks.append(("submit", time.monotonic()))
        return real_submit(self, client)

    def finish(self, workers):
        marks.append(("finish", time.monotonic()))
        return real_finish(self, workers)

    WorkQueue.result, garun.GARun.submit, garun.GARun.finish = result, submit, finish
    spec = RunSpec().with_flat({"name": "timeline", "generations": args.generations, "population": args.population,
                                "maze": BUILTIN_MAZE})
    with tempfile.TemporaryDirectory() as tmp:
        garun.run(spec, Transport(PoolSettings(workers=args.workers)), out=Path(tmp), quiet=True)
    subs = [t for k, t in marks if k == "submit"]
    fins = [t for k, t in marks if k == "finish"]
    between, wall, busy, rate = [], [], [], []
    for g in range(2, len(fins)):  # generations 3.. (skip the start-up and the long first one)
        t0, t1 = subs[g], fins[g]
        between.append(t0 - fins[g - 1])
        wall.append(t1 - t0)
        inside = [(s, w) for t, s, w in computed if t0 < t <= t1]
        cpu = sum(s for s, _ in inside)
        busy.append(cpu / (args.workers * (t1 - t0)))
        rate.append(sum(w for _, w in inside) / cpu)
    med = statistics.median
    print(f"{args.workers} workers, {args.population} genomes, generations 3-{args.generations}, medians:")
    print(f"  between generations (ranking, elites, next batch): {1e3 * med(between):.1f} ms")
    print(f"  batch wall time: {1e3 * med(wall):.1f} ms; workers busy {100 * med(busy):.0f} % of it")
    print(f"  compute rate per worker inside the pool: {med(rate) / 1e6:.2f} M agent-steps/s")


if __name__ == "__main__":
    main()
