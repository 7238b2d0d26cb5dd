"""What the pool's checks against lying workers cost on an honest pool (docs/PERFORMANCE.md).

    python benchmarks/recheck_cost.py [--population 1000] [--generations 40] [--repeats 2]

Runs the same GA run (seed 1, 2 local workers) with `--recheck` 0.03 (the default) and 0 (only
every identity's first results and each generation's elites are checked), alternately, and
prints per setting the wall time, agent-steps/s, coordinator CPU, results checked a second time
and items evaluated in the coordinator. The histories must be identical (printed).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from common.model.maze import BUILTIN_MAZE  # the maze docs/PERFORMANCE.md's figures are measured in

ROOT = Path(__file__).resolve().parent.parent


def run(out: Path, recheck: float, population: int, generations: int) -> dict:
    cmd = [sys.executable, "-m", "coordinator", "run", "--out", str(out), "--name", "rc", "--seed", "1",
           "--population", str(population), "--generations", str(generations), "--workers", "2",
           "--recheck", str(recheck), "--maze", BUILTIN_MAZE, "--quiet", "--jsonl"]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0:
        sys.exit(f"run failed:\n{res.stderr[-3000:]}")
    summary = json.loads(res.stdout.strip().splitlines()[-1])["summary"]
    summary["history_sha"] = hashlib.sha256((out / "rc-1" / "history.csv").read_bytes()).hexdigest()[:12]
    return summary


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--population", type=int, default=1000)
    ap.add_argument("--generations", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        run(Path(tmp) / "warm-up", 0.03, 20, 2)  # the kernel compiled and cached before anything is timed
        for k in range(a.repeats):
            for rc in (0.03, 0.0):
                rows.append((rc, run(Path(tmp) / f"{rc}-{k}", rc, a.population, a.generations)))
    print(f"{a.population} genomes x {a.generations} generations, seed 1, 2 local workers")
    print("| recheck | wall s | M agent-steps/s | coordinator CPU s | second opinions | evaluated in the coordinator "
          "| history |")
    print("|---|---|---|---|---|---|---|")
    for rc, s in rows:
        print(f"| {rc} | {s['wall_s']:.1f} | {s['agent_steps_per_s'] / 1e6:.2f} | {s['coordinator_cpu_s']:.1f} | "
              f"{s.get('rechecks', '-')} | {s.get('evaluated_in_process', '-')} | {s['history_sha']} |")


if __name__ == "__main__":
    main()
