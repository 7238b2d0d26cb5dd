"""A study's fingerprints with and without shared prefixes, alternating, on kept runs' agents
(docs/PERFORMANCE.md): the batch `coordinator study` sends for each run (its fingerprinted
genomes: every 10th generation's best and its agents, noiseless default, single-token and
task-3 conditions plus 100 noisy default episodes), computed here on one core, and every
outcome compared with the fingerprints the study saved.

    python benchmarks/fingerprint_ab.py [STUDY_RUNS_DIR] [--runs 3] [--rounds 3]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from common.model.evaluate import evaluate_episodes  # noqa: E402
from common.model.genome import load_genome  # noqa: E402
from coordinator.ga.rundir import RunDir  # noqa: E402
from coordinator.study.fingerprint import FingerprintBatch, load_fingerprints  # noqa: E402


def batch_of(run: Path):
    """The fingerprint batch of a kept run's agents (the genomes kept of it) and its saved fingerprints."""
    spec = RunDir.open(run).spec
    saved = load_fingerprints(run)
    gens = sorted({saved["agent1"], saved["agent1_alt"], saved["agent2"]})
    fb = FingerprintBatch(np.stack([load_genome(run / "best" / f"gen_{g:05d}.npz") for g in gens]), spec)
    return fb, spec, [saved["fingerprints"][g] for g in gens]


def compute(fb: FingerprintBatch, spec, share: bool):
    p = fb.work.episodes
    return evaluate_episodes(p.genomes, p.genome_index, p.left, p.right, p.x0, spec.maze.load(), spec.model, share)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs_dir", nargs="?", type=Path, default=Path("docs/study/reconstruction-full/runs"))
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args(argv)
    batches = [batch_of(r) for r in sorted(a.runs_dir.iterdir())[:a.runs]]
    for fb, spec, _ in batches[:1]:
        compute(fb, spec, True)  # compiled
    times = {True: [], False: []}
    steps = {}
    for _ in range(a.rounds):
        for share in (True, False):
            t0 = time.perf_counter()
            res = [compute(fb, spec, share) for fb, spec, _ in batches]
            times[share].append(time.perf_counter() - t0)
            steps[share] = (sum(r.agent_steps for r in res), sum(r.simulated for r in res))
            outcomes = res
    same = True
    for (fb, spec, saved), r in zip(batches, outcomes):
        fb.sub = type("Sub", (), {"results": {k: getattr(r, k) for k in ("judgment", "steps", "crashes", "perceived")}})
        for a_fp, b_fp in zip(fb.fingerprints(), saved):
            same &= all(np.array_equal(getattr(a_fp, k), getattr(b_fp, k))
                        for k in ("default", "default_crashes", "single", "single_steps", "task3", "noisy"))
    n = sum(len(fb.genomes) for fb, _, _ in batches)
    print(f"fingerprints of {n} agents of {len(batches)} runs in {a.runs_dir}, {a.rounds} alternating rounds, one core:")
    for share in (True, False):
        print(f"  {'shared prefixes' if share else 'every episode alone'}: median {statistics.median(times[share]):.2f} s "
              f"({steps[share][0]:,} agent-steps of episodes, {steps[share][1]:,} simulated)")
    print(f"  speed-up {statistics.median(times[False]) / statistics.median(times[True]):.2f} x; "
          f"fingerprints {'identical to' if same else 'DIFFERENT from'} those the study saved")


if __name__ == "__main__":
    main()
