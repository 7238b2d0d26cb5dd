"""What the checks against lying workers cost on an honest pool (docs/PERFORMANCE.md, issue 27).

    python benchmarks/checks_cost.py [--population 1000] [--generations 20] [--repeats 2]

The same GA run (seed 1, built-in maze) three ways, alternately: on the job's own 2 workers
(trusted: nothing of theirs is computed again), on 2 workers started by hand (`worker --connect`:
every result of their probation, `probation` results each, is computed again by the job itself,
here the coordinator, then `recheck` of them), and on those 2 with the checks off but the elites
(`--probation 0 --recheck 0`).  Prints per run the wall time from the coordinator's start,
agent-steps/s, coordinator CPU and what the coordinator computed; every history must be the
same (printed).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from common.model.maze import BUILTIN_MAZE  # noqa: E402  (the maze docs/PERFORMANCE.md's figures are measured in)
from common.wire.zconfig import free_port  # noqa: E402

WAYS = {"own workers": [], "started by hand": [], "by hand, checks off": ["--probation", "0", "--recheck", "0"]}


def run(out: Path, way: str, population: int, generations: int) -> dict:
    port = free_port()
    local = way == "own workers"
    cmd = [sys.executable, "-m", "coordinator", "run", "--out", str(out), "--name", "cc", "--seed", "1",
           "--population", str(population), "--generations", str(generations), "--maze", BUILTIN_MAZE,
           "--quiet", "--jsonl", *WAYS[way], "--workers", "2" if local else "0", "--listen", f"tcp/127.0.0.1:{port}"]
    t0 = time.monotonic()
    c = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    workers = [] if local else [
        subprocess.Popen([sys.executable, "-m", "worker", "--connect", f"tcp/127.0.0.1:{port}", "--jobs", "1",
                          "--log-level", "WARNING"], cwd=ROOT) for _ in range(2)]
    try:
        stdout, stderr = c.communicate(timeout=3600)
        wall = time.monotonic() - t0
    finally:
        for w in workers:
            w.terminate()
            w.wait(10)
    if c.returncode != 0:
        sys.exit(f"run failed:\n{stderr[-3000:]}")
    summary = json.loads(stdout.strip().splitlines()[-1])["summary"]
    summary["wall_from_start_s"] = wall
    summary["history_sha"] = hashlib.sha256((out / "cc-1" / "history.csv").read_bytes()).hexdigest()[:12]
    return summary


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--population", type=int, default=1000)
    ap.add_argument("--generations", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        run(Path(tmp) / "warm-up", "own workers", 20, 2)  # the kernel compiled and cached before anything is timed
        for k in range(a.repeats):
            for way in WAYS:
                rows.append((way, run(Path(tmp) / f"{k}-{len(rows)}", way, a.population, a.generations)))
    print(f"{a.population} genomes x {a.generations} generations, seed 1, 2 workers, built-in maze")
    print("| workers | wall s (from the start) | M agent-steps/s | coordinator CPU s | computed by the coordinator "
          "| second opinions on workers | rollbacks | history |")
    print("|---|---|---|---|---|---|---|---|")
    for way, s in rows:
        print(f"| {way} | {s['wall_from_start_s']:.1f} | {s['agent_steps_per_s'] / 1e6:.2f} | "
              f"{s['coordinator_cpu_s']:.1f} | {s['evaluated_in_process']} | {s['rechecks']} | {s['rollbacks']} | "
              f"{s['history_sha']} |")


if __name__ == "__main__":
    main()
