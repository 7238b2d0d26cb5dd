"""The kernel's speed in several versions of the sources, measured alternately.

    python benchmarks/kernel_ab.py [--rev REV ...] [--lanes N ...] [--unshared] [--run RUN_DIR] [--rounds 3]

The versions: the working tree as it is, each git revision given by --rev (`git archive`), and
the working tree with each lane count given by --lanes (codegen.LANES set and the step
regenerated), and with --unshared the working tree running every episode alone (`bench
--no-share`: no shared prefixes).  Round after round, each version runs `coordinator bench --cores 1` (K, the
bench's 200 random genomes) and, with --run, `coordinator bench --run RUN_DIR` (K_run, the
run's own population), so that every version sees the same machine states.  Prints the median
of each over the rounds.  Episodes do not depend on these choices (tests/test_kernel_exact.py).
"""
from __future__ import annotations

import argparse
import io
import json
import re
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("common", "coordinator")


def working_tree(dst: Path, packages=PACKAGES) -> Path:
    for pkg in packages:
        shutil.copytree(ROOT / pkg, dst / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return dst


def revision(dst: Path, rev: str, packages=PACKAGES) -> Path:
    tar = subprocess.run(["git", "archive", rev, *packages], cwd=ROOT, capture_output=True, check=True).stdout
    dst.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(tar)) as tf:
        tf.extractall(dst, filter="data")
    return dst


def with_lanes(dst: Path, lanes: int) -> Path:
    working_tree(dst)
    cg = dst / "common" / "model" / "codegen.py"
    text, n = re.subn(r"^LANES = \d+", f"LANES = {lanes}", cg.read_text(), count=1, flags=re.M)
    if n != 1:
        sys.exit("kernel_ab.py: no `LANES = ` line in codegen.py")
    cg.write_text(text)
    subprocess.run([sys.executable, "-m", "common.model.codegen"], cwd=dst, check=True, capture_output=True)
    return dst


def bench(root: Path, *args) -> float:
    out = subprocess.run([sys.executable, "-m", "coordinator", "bench", "--json", *args], cwd=root,
                         capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(out.stderr[-2000:])
    return json.loads(out.stdout)["agent_steps_per_s_1core"]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rev", action="append", default=[], help="a git revision to compare (repeatable)")
    ap.add_argument("--lanes", type=int, action="append", default=[], help="the working tree with this LANES (repeatable)")
    ap.add_argument("--unshared", action="store_true", help="also the working tree without shared prefixes")
    ap.add_argument("--run", help="a run directory with a checkpoint: also measure K_run")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args(argv)
    run = str(Path(a.run).resolve()) if a.run else None
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        roots = {"working tree": working_tree(t / "wt")}
        roots.update({f"rev {r}": revision(t / f"rev{i}", r) for i, r in enumerate(a.rev)})
        roots.update({f"{n} lanes": with_lanes(t / f"lanes{n}", n) for n in a.lanes})
        flags = {v: [] for v in roots}
        if a.unshared:
            roots["working tree, unshared"] = roots["working tree"]
            flags["working tree, unshared"] = ["--no-share"]
        k = {v: [] for v in roots}
        kr = {v: [] for v in roots}
        for r in range(a.rounds):
            for v, root in roots.items():
                k[v].append(bench(root, "--cores", "1", *flags[v]))
                if run:
                    kr[v].append(bench(root, "--run", run, *flags[v]))
            print(f"round {r + 1}: " + "  ".join(
                f"{v}: K {k[v][-1] / 1e6:.2f} M" + (f" K_run {kr[v][-1] / 1e6:.2f} M" if run else "") for v in roots),
                flush=True)
    print("| version | K (median) | K_run (median) | K_run / K |")
    print("|---|---|---|---|")
    for v in roots:
        km = statistics.median(k[v])
        krm = statistics.median(kr[v]) if run else None
        print(f"| {v} | {km / 1e6:.2f} M | " + (f"{krm / 1e6:.2f} M | {krm / km:.3f} |" if run else "- | - |"))


if __name__ == "__main__":
    main()
