"""A rogue job taking the workers' time (issue 36): a queryable up before the workers that answers
every work query at once with items, of the real job's id and of a made-up one (tests/helpers.py
`Rogue`): "costly" ones of about 2 x 10^9 agent-steps (past what an item may ask for: refused at
their decode), "heavy" ones as costly as an item may be (3 x 10^7 agent-steps, about 1.4 s of a core each) or
small "bogus" ones.  The run's wall time with two workers started by hand, unkeyed or holding the
run's key, against the same run undisturbed; histories compared; what the workers gave the rogue.

    python benchmarks/rogue_cost.py [--modes costly heavy] [--workers unkeyed keyed] [--population 300] [--generations 40]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from tempfile import mkdtemp

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the tests' rogue (as benchmarks/flood.py takes their flood)

from common.wire.zconfig import free_port  # noqa: E402
from helpers import Rogue, job_id  # noqa: E402
from run_rate import with_workers_by_hand  # noqa: E402


RUN_DIR = "rc-24"  # (--name rc --seed 24)


def timed(out: Path, run: list[str], mode: str | None, keyed: bool) -> tuple[float, str, dict, dict]:
    """(seconds from the workers' start to the run's end, history, summary, the rogue's counts)."""
    port = free_port()
    router = subprocess.Popen([sys.executable, "-m", "coordinator.router", "--listen", f"tcp/127.0.0.1:{port}"],
                              cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rogue = c = None
    try:
        if mode is not None:
            rogue = Rogue(port, mode)
        lines = out / "coordinator.jsonl"
        with open(lines, "w") as fh:
            c = subprocess.Popen([sys.executable, "-m", "coordinator", "run", "--quiet", "--jsonl", "--out", str(out),
                                  *run, "--workers", "0", "--connect", f"tcp/127.0.0.1:{port}"], cwd=ROOT, stdout=fh)
        job = job_id(port)
        if rogue is not None:
            rogue.job = job
        flags = []
        if keyed:
            key, end = out / RUN_DIR / "worker.key", time.monotonic() + 60
            while not (key.exists() and key.stat().st_size) and time.monotonic() < end:
                time.sleep(0.05)
            flags = ["--key", str(key)]
        wall = with_workers_by_hand(c, port, 2, *flags)
    finally:
        if rogue is not None:
            rogue.close()
        if c is not None and c.poll() is None:
            c.kill()
        router.terminate()
        router.wait(10)
    summary = json.loads(lines.read_text().strip().splitlines()[-1])["summary"]
    return wall, (Path(summary["run_dir"]) / "history.csv").read_text(), summary, dict(rogue.counts if rogue else {})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", nargs="+", choices=["costly", "heavy", "bogus"], default=["costly", "heavy"])
    ap.add_argument("--workers", nargs="+", choices=["unkeyed", "keyed"], default=["unkeyed", "keyed"])
    ap.add_argument("--population", type=int, default=300)
    ap.add_argument("--generations", type=int, default=40)
    a = ap.parse_args()
    run = ["--name", "rc", "--seed", "24", "--population", str(a.population), "--generations", str(a.generations)]
    tmp = Path(mkdtemp(prefix="rogue-cost-"))
    for workers in a.workers:
        keyed = workers == "keyed"
        (tmp / f"{workers}-plain").mkdir()
        plain, history, s, _ = timed(tmp / f"{workers}-plain", run, None, keyed)
        print(f"{workers} workers, undisturbed: {plain:.1f} s (2 workers by hand, {a.population} genomes x "
              f"{a.generations} generations)", flush=True)
        for mode in a.modes:
            (tmp / f"{workers}-{mode}").mkdir()
            wall, h, s, counts = timed(tmp / f"{workers}-{mode}", run, mode, keyed)
            print(f"{workers} workers, a rogue answering {mode} items: {wall:.1f} s ({wall / plain:.2f} x); "
                  f"the rogue's items computed {counts['results']}, refused at their decode {counts['refused']}, "
                  f"answers {counts['answers']}; history {'identical' if h == history else 'DIFFERENT'}", flush=True)


if __name__ == "__main__":
    main()
