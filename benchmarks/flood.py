"""A flood of fresh identities (issue 36): N clients asking every job for work without pause and
without proofs (every ask a new identity), present before the first honest worker, from the
run's start or at a resume; the run's wall time against the same run undisturbed, both with two
workers started by hand, timed from the coordinator's start; histories compared, the job's CPU
and the identities it made printed.

    python benchmarks/flood.py [--clients 40 200] [--population 300] [--generations 40] [--at start resume]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from tempfile import mkdtemp

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the tests' flood client (as benchmarks/hoarders.py takes their reader)

from common.wire.zconfig import free_port  # noqa: E402
from helpers import flood  # noqa: E402
from run_rate import halfway, run_or_resume, with_workers_by_hand  # noqa: E402


def timed(out: Path, run: list[str], clients: int, resume: Path | None = None) -> tuple[float, str, dict, dict]:
    """(seconds from the coordinator's start to its end, history, summary, the flood's counts)."""
    port = free_port()
    what = run_or_resume(out, run, resume)
    t0 = time.monotonic()
    lines = out / "coordinator.jsonl"  # (a file, not a pipe: a long run's lines would fill a pipe)
    with open(lines, "w") as fh:
        c = subprocess.Popen([sys.executable, "-m", "coordinator", "run", "--quiet", "--jsonl", *what, "--workers",
                              "0", "--listen", f"tcp/127.0.0.1:{port}"], cwd=ROOT, stdout=fh)
    stop, counts = threading.Event(), {}
    t = threading.Thread(target=flood, args=(port, clients, stop, counts), daemon=True)
    try:
        if clients:
            t.start()
            end = time.monotonic() + 60
            while counts.get("answers", 0) < clients and time.monotonic() < end:  # the flood is in first
                time.sleep(0.02)
        with_workers_by_hand(c, port)
        wall = time.monotonic() - t0
    finally:
        stop.set()
        if clients:
            t.join(10)
    summary = json.loads(lines.read_text().strip().splitlines()[-1])["summary"]
    return wall, (Path(summary["run_dir"]) / "history.csv").read_text(), summary, dict(counts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, nargs="+", default=[40, 200])
    ap.add_argument("--population", type=int, default=300)
    ap.add_argument("--generations", type=int, default=40)
    ap.add_argument("--at", nargs="+", choices=["start", "resume"], default=["start", "resume"])
    a = ap.parse_args()
    run = ["--name", "fl", "--seed", "24", "--population", str(a.population), "--generations", str(a.generations)]
    tmp = Path(mkdtemp(prefix="flood-"))
    for at in a.at:
        resume = halfway(tmp / "half", run, a.generations) if at == "resume" else None
        (tmp / f"{at}-plain").mkdir()
        plain, history, s, _ = timed(tmp / f"{at}-plain", run, 0, resume)
        print(f"{at}, undisturbed: {plain:.1f} s, coordinator CPU {s['coordinator_cpu_s']:.1f} s "
              f"(2 workers by hand, {a.population} genomes x {a.generations} generations)", flush=True)
        for n in a.clients:
            (tmp / f"{at}-f{n}").mkdir()
            wall, h, s, counts = timed(tmp / f"{at}-f{n}", run, n, resume)
            print(f"{at}, {n} flood clients before any worker: {wall:.1f} s ({wall / plain:.2f} x), coordinator CPU "
                  f"{s['coordinator_cpu_s']:.1f} s, {s['identities']:,} identities made, {counts.get('asks', 0):,} asks, "
                  f"{counts.get('items', 0)} items to the flood, {s['items']} items in all, "
                  f"history {'identical' if h == history else 'DIFFERENT'}", flush=True)


if __name__ == "__main__":
    main()
