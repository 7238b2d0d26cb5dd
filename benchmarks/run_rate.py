"""A run directory's steady rate: its generations from the second on (the first includes the
workers' start), from timing.csv (wall time per generation) and history.csv (agent-steps per
generation), and `coordinator` run from a benchmark.  Shared by the benchmarks that time whole runs."""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def coordinator(*args) -> str:
    """`coordinator ARGS` of this tree; its stdout, or the end of its stderr and exit."""
    out = subprocess.run([sys.executable, "-m", "coordinator", *args], capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        sys.exit(f"coordinator {' '.join(args)} failed:\n{out.stderr[-3000:]}")
    return out.stdout


def halfway(out: Path, run: list[str], generations: int) -> Path:
    """`run` stopped after half its `generations` on the job's own workers, in `out`: its run
    directory, whose checkpoint every case of a benchmark then resumes."""
    subprocess.run([sys.executable, "-m", "coordinator", "run", "--quiet", "--out", str(out), *run,
                    "--workers", "2", "--stop-after", str(generations // 2)], cwd=ROOT, check=True)
    return next(Path(out).iterdir())


def run_or_resume(out: Path, run: list[str], resume: Path | None = None) -> list[str]:
    """`coordinator run`'s arguments for `run` into `out`, or for the resume of a copy of the run
    directory `resume` made in `out` (so that every case resumes the same checkpoint)."""
    if resume is None:
        return ["--out", str(out), *run]
    import shutil

    shutil.copytree(resume, out / resume.name)
    return ["--resume", str(out / resume.name)]


def with_workers_by_hand(c: subprocess.Popen, port: int, n: int = 2, *flags) -> float:
    """Start `n` workers by hand (`worker --connect` the loopback `port`, with `flags`), wait for
    the coordinator `c` to end, stop them all; the seconds it took from here."""
    import time

    t0 = time.monotonic()
    workers = []
    try:
        workers = [subprocess.Popen([sys.executable, "-m", "worker", "--connect", f"tcp/127.0.0.1:{port}",
                                     "--log-level", "WARNING", *flags], cwd=ROOT) for _ in range(n)]
        c.wait(1800)
        return time.monotonic() - t0
    finally:
        for w in workers:
            w.terminate()
        for w in workers:
            w.wait(10)
        if c.poll() is None:
            c.kill()


def steady(run_dir: Path, first: int = 2) -> dict:
    """{wall_s, agent_steps, steps_per_s, rows}: generations `first`.. of the run in `run_dir`
    (`rows`: their timing.csv rows)."""
    with open(Path(run_dir) / "timing.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["generation"]) >= first]
    with open(Path(run_dir) / "history.csv") as fh:
        steps = {int(r["generation"]): int(r["agent_steps"]) for r in csv.DictReader(fh)}
    wall = sum(float(r["wall_s"]) for r in rows)
    work = sum(steps[int(r["generation"])] for r in rows)
    return {"wall_s": wall, "agent_steps": work, "steps_per_s": work / wall, "rows": rows}
