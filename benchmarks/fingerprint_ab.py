"""A study's fingerprints with and without shared prefixes, alternating, on kept runs' agents
(docs/PERFORMANCE.md): the batch `coordinator study` sends for each run (its fingerprinted
genomes: every 10th generation's best and its agents, noiseless default, single-token and
task-3 conditions plus 100 noisy default episodes), computed here on one core, and every
outcome compared with the fingerprints the study saved.

    python benchmarks/fingerprint_ab.py [STUDY_RUNS_DIR] [--runs 3] [--rounds 3] [--rev REV ...]

With --rev, the same batches are also timed in that git revision's sources (`git archive`; a
revision before shared prefixes has one way to run them), in a child process per version and
round, alternating; every version's outcomes are compared with this tree's.  Times are thread
CPU time (the machine's other load weighs less than on the wall clock).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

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


CHILD = """
import hashlib, inspect, json, sys, time
import numpy as np
from common.model.evaluate import evaluate_episodes
from common.model.maze import shipped_maze
d = np.load(sys.argv[1])
m = shipped_maze(sys.argv[2])
n = int(d["n"])
modes = [True, False] if "share" in inspect.signature(evaluate_episodes).parameters else [None]
def run(share):
    kw = {} if share is None else {"share": share}
    return [evaluate_episodes(d[f"g{i}"], d[f"i{i}"], d[f"l{i}"], d[f"r{i}"], d[f"x{i}"], m, **kw) for i in range(n)]
h = hashlib.sha256()
for r in run(modes[0]):
    for a in (r.judgment, r.steps, r.crashes, r.perceived):
        h.update(np.ascontiguousarray(a, dtype=np.int64).tobytes())
out = {"digest": h.hexdigest()}
for share in modes:
    t0 = time.thread_time()
    run(share)
    out["old" if share is None else ("shared" if share else "alone")] = time.thread_time() - t0
print(json.dumps(out))
"""


def revisions(batches, revs: list[str], rounds: int) -> None:
    """The batches timed in this tree and in each revision, a child process each, alternating."""
    from kernel_ab import revision, working_tree

    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        npz = t / "batches.npz"
        arrays = {}
        for i, (fb, _, _) in enumerate(batches):
            p = fb.work.episodes
            arrays.update({f"g{i}": p.genomes, f"i{i}": p.genome_index, f"l{i}": p.left, f"r{i}": p.right,
                           f"x{i}": p.x0})
        np.savez(npz, n=len(batches), **arrays)
        maze = batches[0][1].maze.name.removesuffix(".maze")
        roots = {"working tree": working_tree(t / "wt")}
        roots.update({r: revision(t / f"rev{i}", r) for i, r in enumerate(revs)})
        got = {v: [] for v in roots}
        for _ in range(rounds + 1):  # the first round compiles each version's kernel and is not counted
            for v, root in roots.items():
                out = subprocess.run([sys.executable, "-c", CHILD, str(npz), maze], cwd=root, capture_output=True,
                                     text=True, env=dict(os.environ, PYTHONPATH=str(root)))
                if out.returncode != 0:
                    sys.exit(out.stderr[-2000:])
                got[v].append(json.loads(out.stdout))
        ours = got["working tree"][-1]
        print(f"the same batches in child processes, {rounds} alternating rounds (thread CPU time, median):")
        for v, res in got.items():
            res = res[1:]
            times = {k: statistics.median(r[k] for r in res) for k in ("shared", "alone", "old") if k in res[0]}
            same = all(r["digest"] == ours["digest"] for r in res)
            line = ", ".join(f"{k} {t:.3f} s" for k, t in times.items())
            print(f"  {v}: {line}; outcomes {'identical' if same else 'DIFFERENT'}")
            if v != "working tree":
                base = min(times.values())
                print(f"    working tree shared against it: {base / statistics.median(r['shared'] for r in got['working tree'][1:]):.2f} x")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs_dir", nargs="?", type=Path, default=Path("docs/study/reconstruction-full/runs"))
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--rev", action="append", default=[], help="also time the batches in this git revision (repeatable)")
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
    if a.rev:
        revisions(batches, a.rev, a.rounds)


if __name__ == "__main__":
    main()
