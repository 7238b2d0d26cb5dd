"""The pool's throughput against the latency between the workers and the router, and against the
item size (issue 20, item 6; docs/PERFORMANCE.md, "Workers far away").

    sudo python benchmarks/latency.py [--delays 0,10,50,200] [--item-seconds 0.1,0.25,1.0]
                                      [--population 1000] [--generations 6]

The Docker Compose topology in Linux network namespaces (tests/netns.py): the router, the
coordinator and two workers (1 process each) on hosts of their own on a bridge.  Each worker
reaches the router through a delay-and-forward TCP proxy on its own host that holds every byte
D ms in each direction (a round trip of 2 D; `direct` is the same topology without proxies).
For each delay the router, proxies and workers are started once and serve one `coordinator run`
per item size (`--item-seconds`, a pool setting), one after the other; each is a fresh job, so
each starts with unproven workers.  Measured over generations 2..G of each run (timing.csv: the
first generation, the workers' first contact, is left out): agent-steps/s, generations/s, the
items per generation (median) and the summary's duplicates (backup and straggler copies).
Needs root (namespaces); every namespace, veth and process is removed at the end.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import netns  # noqa: E402
from run_rate import steady  # noqa: E402
from common.model.maze import BUILTIN_MAZE  # noqa: E402  (the maze docs/PERFORMANCE.md's figures are measured in)


def measure(run_dir: Path) -> dict:
    r = steady(run_dir)
    timing, wall = r["rows"], r["wall_s"]
    return {"steps_per_s": r["steps_per_s"], "gens_per_s": len(timing) / wall, "wall_s": wall,
            "items_per_gen": statistics.median(int(t["items"]) for t in timing),
            "steps_per_gen": r["agent_steps"] / len(timing)}


def one_delay(delay_ms: float | None, sizes: list[float], args, tmp: Path) -> list[dict]:
    """One topology with workers `delay_ms` from the router (None: no proxy), a run per item size."""
    net = netns.Network()
    out = []
    try:
        dep = netns.Deployment(net, tmp)
        dep.router()
        coord = net.host("coord")
        workers = [net.host(f"w{k + 1}") for k in range(args.workers)]
        if delay_ms is not None:
            for h in workers:
                dep.proxy(h, delay_ms)
        for h in workers:
            dep.worker(h)
        for k, size in enumerate(sizes):
            env = {"RUN_NAME": f"lat{k}", "RUN_SEED": str(args.seed), "POPULATION": str(args.population),
                   "GENERATIONS": str(args.generations)}
            t0 = time.time()
            c = dep.coordinator(coord, env, "--item-seconds", str(size), "--maze", BUILTIN_MAZE,
                                log_name=f"coordinator-{k}")
            code = c.wait(args.timeout)
            if code != 0:
                raise SystemExit(f"run failed ({code}):\n{c.stderr()}")
            summary = json.loads(c.all_lines[-1])["summary"]
            m = measure(Path(summary["run_dir"]))
            m.update(delay=delay_ms, item_seconds=size, duplicates=summary["duplicates"],
                     workers=summary["workers"], run_s=time.time() - t0)
            out.append(m)
            print(f"  delay {'direct' if delay_ms is None else f'{delay_ms:g} ms'}, item {size:g} s: "
                  f"{m['steps_per_s'] / 1e6:.2f} M agent-steps/s, {m['gens_per_s']:.2f} gen/s, "
                  f"{m['items_per_gen']:g} items/gen, {m['duplicates']} copies, {m['workers']} workers "
                  f"computed ({m['run_s']:.0f} s)", file=sys.stderr, flush=True)
    finally:
        left = net.close()
        if left:
            print(f"left behind: {left}", file=sys.stderr)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--delays", default="0,10,50,200", help="ms each way, comma-separated")
    ap.add_argument("--direct", action=argparse.BooleanOptionalAction, default=True,
                    help="also measure without proxies (default: yes)")
    ap.add_argument("--item-seconds", default="0.1,0.25,1.0")
    ap.add_argument("--population", type=int, default=1000)
    ap.add_argument("--generations", type=int, default=6)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2, help="worker hosts (one process each)")
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds a run may take")
    args = ap.parse_args(argv)
    why = netns.unavailable()
    if why:
        sys.exit(f"benchmarks/latency.py: network namespaces: {why}")
    from coordinator.bench import machine

    delays = ([None] if args.direct else []) + [float(d) for d in args.delays.split(",")]
    sizes = [float(s) for s in args.item_seconds.split(",")]
    print(f"machine: {machine()}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="latency-") as tmp:
        for k, d in enumerate(delays):
            sub = Path(tmp) / f"d{k}"
            sub.mkdir()
            rows += one_delay(d, sizes, args, sub)
    print(f"\npopulation {args.population}, generations 2-{args.generations}, {args.workers} workers "
          f"(1 process each), seed {args.seed}; agent-steps/s (M) | generations/s | items per generation")
    head = "| added latency, each way | " + " | ".join(f"item_seconds {s:g}" for s in sizes) + " |"
    print(head)
    print("|---|" + "---|" * len(sizes))
    for d in delays:
        cells = []
        for s in sizes:
            m = next(r for r in rows if r["delay"] == d and r["item_seconds"] == s)
            cells.append(f"{m['steps_per_s'] / 1e6:.2f} M, {m['gens_per_s']:.2f} gen/s, {m['items_per_gen']:g} items")
        name = "none (no proxy)" if d is None else f"{d:g} ms"
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
