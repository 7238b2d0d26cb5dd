"""What one generation of a run is made of: the time between generations, the batch's wall
time, how busy the workers are inside it, and their compute rate, from a timeline of the
queue's leases and results (docs/PERFORMANCE.md, "The whole run"); and where the batch's
wall time goes outside the workers' compute: from the batch's opening to its first lease,
from its last accepted result to its end, and the coordinator's own computing in it (the
second opinions and the elites it confirms).

    python benchmarks/generation_timeline.py [--workers 2] [--generations 12] [--population 1000] [--maze NAME]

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
    ap.add_argument("--maze", help="a shipped maze or a maze file (default: the built-in maze)")
    args = ap.parse_args(argv)

    from coordinator.ga import run as garun
    from coordinator.pool.queue import WorkQueue
    from coordinator.pool.session import PoolSettings, Transport
    from common.model.maze import BUILTIN_MAZE  # the maze docs/PERFORMANCE.md's figures are measured in
    from coordinator.inprocess import TMazeEvaluator
    from coordinator.spec import RunSpec

    marks: list[tuple[str, float]] = []  # ("submit" | "finish", time)
    computed: list[tuple[float, float, int]] = []  # (time, worker-reported seconds, agent-steps)
    leased: list[float] = []  # times an item was handed out
    own: list[tuple[float, float]] = []  # (end time, seconds) of each item the coordinator computed
    real_result, real_submit, real_finish = WorkQueue.result, garun.GARun.submit, garun.GARun.finish
    real_request = WorkQueue.request

    def request(self, *a, **kw):
        item = real_request(self, *a, **kw)
        if item is not None:
            leased.append(time.monotonic())
        return item

    def timed(real):
        def call(self, *a, **kw):
            t = time.monotonic()
            out = real(self, *a, **kw)
            own.append((time.monotonic(), time.monotonic() - t))
            return out
        return call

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
    WorkQueue.request = request
    TMazeEvaluator.compute, TMazeEvaluator.compute_units = timed(TMazeEvaluator.compute), timed(TMazeEvaluator.compute_units)
    spec = RunSpec().with_flat({"name": "timeline", "generations": args.generations, "population": args.population,
                                "maze": args.maze or BUILTIN_MAZE})
    with tempfile.TemporaryDirectory() as tmp:
        garun.run(spec, Transport(PoolSettings(workers=args.workers)), out=Path(tmp), quiet=True)
    subs = [t for k, t in marks if k == "submit"]
    fins = [t for k, t in marks if k == "finish"]
    between, wall, busy, rate, first, last, mine = [], [], [], [], [], [], []
    for g in range(2, len(fins)):  # generations 3.. (skip the start-up and the long first one)
        t0, t1 = subs[g], fins[g]
        between.append(t0 - fins[g - 1])
        wall.append(t1 - t0)
        inside = [(s, w) for t, s, w in computed if t0 < t <= t1]
        cpu = sum(s for s, _ in inside)
        busy.append(cpu / (args.workers * (t1 - t0)))
        rate.append(sum(w for _, w in inside) / cpu)
        first.append(min(t for t in leased if t > t0) - t0)
        last.append(t1 - max(t for t, _, _ in computed if t0 < t <= t1))
        mine.append(sum(s for t, s in own if t0 < t <= t1))
    med = statistics.median
    print(f"{args.workers} workers, {args.population} genomes, generations 3-{args.generations}, medians:")
    print(f"  between generations (ranking, elites, next batch): {1e3 * med(between):.1f} ms")
    print(f"  batch wall time: {1e3 * med(wall):.1f} ms; workers busy {100 * med(busy):.0f} % of it")
    print(f"  compute rate per worker inside the pool: {med(rate) / 1e6:.2f} M agent-steps/s")
    print(f"  batch opened -> first item leased: {1e3 * med(first):.2f} ms; last result in -> batch done: "
          f"{1e3 * med(last):.2f} ms; the coordinator computing inside the batch: {1e3 * med(mine):.2f} ms")


if __name__ == "__main__":
    main()
