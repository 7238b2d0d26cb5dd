"""A user's own workers started by hand with the run's key (issue 36): the wall time of a run with
`--workers 0` and keyed workers started by hand, against the same run with its local workers;
timed from the coordinator's start to its end, alternating, histories compared.

    python benchmarks/keyed.py [--population 1000] [--generations 60] [--repeats 3]

Cases: `local` (the run's own workers, every core), `keyed-1x2` (one worker process by hand,
`worker --key`, its threads on every core), `keyed-2x1` (two processes by hand, a thread each).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from tempfile import mkdtemp

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from common.wire.zconfig import free_port  # noqa: E402

CASES = {"local": None, "keyed-1x2": [["--threads", str(os.cpu_count() or 1)]],
         "keyed-2x1": [["--threads", "1"], ["--threads", "1"]]}


def timed(out: Path, run: list[str], workers) -> tuple[float, str, dict]:
    """(seconds from the coordinator's start to its end, history, summary)."""
    port = free_port()
    local = ["--workers", "-1"] if workers is None else ["--workers", "0"]
    t0 = time.monotonic()
    c = subprocess.Popen([sys.executable, "-m", "coordinator", "run", "--out", str(out), "--quiet", "--jsonl", *run,
                          *local, "--listen", f"tcp/127.0.0.1:{port}"], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    procs = []
    try:
        if workers is not None:
            while not list(out.glob("*/worker.key")) or not next(out.glob("*/worker.key")).stat().st_size:
                if c.poll() is not None:
                    raise SystemExit(c.stderr.read())
                time.sleep(0.01)
            key = next(out.glob("*/worker.key"))
            for extra in workers:
                procs.append(subprocess.Popen([sys.executable, "-m", "worker", "--connect", f"tcp/127.0.0.1:{port}",
                                               "--key", str(key), *extra], cwd=ROOT, stdout=subprocess.DEVNULL,
                                              stderr=subprocess.DEVNULL))
        stdout, stderr = c.communicate(timeout=3600)
        wall = time.monotonic() - t0
        if c.returncode != 0:
            raise SystemExit(stderr)
    finally:
        for p in procs:
            p.terminate()
            p.wait(10)
    summary = json.loads(stdout.strip().splitlines()[-1])["summary"]
    return wall, (Path(summary["run_dir"]) / "history.csv").read_text(), summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--population", type=int, default=1000)
    ap.add_argument("--generations", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    a = ap.parse_args()
    run = ["--name", "keyed", "--seed", "1", "--population", str(a.population), "--generations", str(a.generations)]
    tmp = Path(mkdtemp(prefix="keyed-"))
    walls = {c: [] for c in a.cases}
    histories = set()
    for r in range(a.repeats):
        for case in a.cases:  # alternating: the machine's speed changes during the afternoon
            wall, hist, summary = timed(tmp / f"{case}-{r}", run, CASES[case])
            walls[case].append(wall)
            histories.add(hist)
            print(f"{case:10s} try {r + 1}: {wall:6.1f} s  (evaluated in process {summary['evaluated_in_process']}, "
                  f"rechecks {summary['rechecks']})", flush=True)
    base = sorted(walls[a.cases[0]])[len(walls[a.cases[0]]) // 2]
    for case in a.cases:
        med = sorted(walls[case])[len(walls[case]) // 2]
        print(f"{case:10s} median {med:6.1f} s  {med / base:5.3f} x {a.cases[0]}")
    print(f"histories identical: {len(histories) == 1}  ({a.population} genomes, {a.generations} generations, "
          f"{os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
