"""The kernel's speed against its number of lanes (codegen.LANES), measured alternately.

    python benchmarks/lanes.py [--lanes 4 8 16] [--run RUN_DIR] [--rounds 3]

For each lane count, a copy of the sources is made with that LANES and its step regenerated;
then, round after round, each copy runs `coordinator bench --cores 1` (K, the bench's 200
random genomes) and, with --run, `coordinator bench --run RUN_DIR` (K_run, the run's own
population), so that every lane count sees the same machine states.  Episodes do not depend on
the lane count (each lane is its own episode; tests/test_kernel_exact.py holds for any LANES).
Prints the median of each over the rounds.
"""
from __future__ import annotations

import argparse
import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def variant(tmp: Path, lanes: int) -> Path:
    root = tmp / f"lanes{lanes}"
    for pkg in ("common", "coordinator"):
        shutil.copytree(ROOT / pkg, root / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    cg = root / "common" / "model" / "codegen.py"
    text, n = re.subn(r"^LANES = \d+", f"LANES = {lanes}", cg.read_text(), count=1, flags=re.M)
    if n != 1:
        sys.exit("lanes.py: no `LANES = ` line in codegen.py")
    cg.write_text(text)
    subprocess.run([sys.executable, "-m", "common.model.codegen"], cwd=root, check=True, capture_output=True)
    return root


def bench(root: Path, *args) -> float:
    out = subprocess.run([sys.executable, "-m", "coordinator", "bench", "--json", *args], cwd=root,
                         capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(out.stderr[-2000:])
    return json.loads(out.stdout)["agent_steps_per_s_1core"]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lanes", type=int, nargs="+", default=[4, 8, 16])
    ap.add_argument("--run", help="a run directory with a checkpoint: also measure K_run")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args(argv)
    run = str(Path(a.run).resolve()) if a.run else None
    with tempfile.TemporaryDirectory() as tmp:
        roots = {n: variant(Path(tmp), n) for n in a.lanes}
        k = {n: [] for n in a.lanes}
        kr = {n: [] for n in a.lanes}
        for r in range(a.rounds):
            for n, root in roots.items():
                k[n].append(bench(root, "--cores", "1"))
                if run:
                    kr[n].append(bench(root, "--run", run))
            print(f"round {r + 1}: " + "  ".join(
                f"{n} lanes K {k[n][-1] / 1e6:.2f} M" + (f" K_run {kr[n][-1] / 1e6:.2f} M" if run else "")
                for n in a.lanes), flush=True)
    print("| lanes | K (median) | K_run (median) | K_run / K |")
    print("|---|---|---|---|")
    for n in a.lanes:
        km = statistics.median(k[n])
        krm = statistics.median(kr[n]) if run else None
        print(f"| {n} | {km / 1e6:.2f} M | " + (f"{krm / 1e6:.2f} M | {krm / km:.3f} |" if run else "- | - |"))


if __name__ == "__main__":
    main()
