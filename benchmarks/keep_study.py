"""Keep a study's finished runs in the repository, and put them back, so that a study longer
than one sitting resumes on a fresh checkout without computing its finished runs again.

    python benchmarks/keep_study.py studies/reconstruction-full            # finished runs -> docs/study/reconstruction-full/runs/
    python benchmarks/keep_study.py studies/reconstruction-full --restore  # and back, before `coordinator study` resumes
    python benchmarks/keep_study.py studies/selection --restore --kept docs/study/readings/runs --only 'bar-[0-9]*'
                                                        # another study's runs of the same specs, by name

A finished run is one whose fingerprints are saved for its own spec: what `coordinator study`
skips.  Kept of it (about 100 kB): settings.json, history.csv, events.jsonl, fingerprints.npz
(the same arrays, compressed), and the best genomes of its agents (so `coordinator analyze RUN
--generation G` works on them).  Left out: the checkpoint and the other best genomes.
A kept run is restored only where the study has no run directory of that name; either way the
copy is checked against the spec hash its settings.json holds.
"""
from __future__ import annotations

import argparse
import fnmatch
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coordinator.ga.rundir import RunDir, RunDirError  # noqa: E402
from coordinator.study.fingerprint import FINGERPRINTS, load_fingerprints  # noqa: E402

import numpy as np  # noqa: E402

FILES = ("settings.json", "history.csv", "events.jsonl")


def finished(run: Path) -> list[int] | None:
    """The generations of a finished run's agents, or None if it is not finished."""
    saved = load_fingerprints(run)
    try:
        rd = RunDir.open(run)
    except RunDirError:
        return None
    if saved is None or saved["spec_hash"] != rd.hash:
        return None
    return sorted({saved["agent1"], saved["agent1_alt"], saved["agent2"]})


def copy_run(src: Path, dst: Path, gens: list[int]) -> None:
    tmp = dst.with_name(dst.name + ".part")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "best").mkdir(parents=True)
    for name in FILES:
        if (src / name).exists():
            shutil.copy2(src / name, tmp / name)
    with np.load(src / FINGERPRINTS, allow_pickle=False) as z:
        np.savez_compressed(tmp / FINGERPRINTS, **{k: z[k] for k in z.files})
    for g in gens:
        best = src / "best" / f"gen_{g:05d}.npz"
        if best.exists():
            shutil.copy2(best, tmp / "best" / best.name)
    shutil.rmtree(dst, ignore_errors=True)
    tmp.rename(dst)


def main(study: Path, kept: Path, restore: bool, only: list[str] = (), skip: list[str] = ()) -> int:
    src, dst = (kept, study / "runs") if restore else (study / "runs", kept)
    if not src.is_dir():
        print(f"nothing to {'restore' if restore else 'keep'}: {src} is not a directory")
        return 0
    dst.mkdir(parents=True, exist_ok=True)
    n = 0
    for run in sorted(p for p in src.iterdir() if p.is_dir() and not p.name.endswith(".part")):
        if only and not any(fnmatch.fnmatchcase(run.name, pat) for pat in only):
            continue
        if any(fnmatch.fnmatchcase(run.name, pat) for pat in skip):
            continue
        gens = finished(run)
        if gens is None:
            continue
        target = dst / run.name
        if restore and target.exists():
            continue  # the study's own directory (finished or resuming) wins
        if not restore and finished(target) == gens:
            continue  # kept already
        copy_run(run, target, gens)
        n += 1
    print(f"{'restored' if restore else 'kept'} {n} finished runs: {src} -> {dst}")
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("study", type=Path, help="the study's directory (studies/NAME)")
    ap.add_argument("--kept", type=Path, default=None, help="where kept runs live (default docs/study/NAME/runs)")
    ap.add_argument("--restore", action="store_true", help="copy kept runs back into the study")
    ap.add_argument("--only", action="append", default=[], metavar="GLOB",
                    help="only the runs whose directory names match (repeatable)")
    ap.add_argument("--skip", action="append", default=[], metavar="GLOB",
                    help="not the runs whose directory names match (repeatable): runs kept elsewhere")
    a = ap.parse_args()
    kept = a.kept or Path("docs/study") / a.study.name / "runs"
    sys.exit(main(a.study, kept, a.restore, a.only, a.skip))
