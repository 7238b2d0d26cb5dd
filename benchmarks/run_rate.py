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
