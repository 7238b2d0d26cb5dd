"""Where the kernel's time goes on short episodes: a cost per agent-step and a cost per episode.

    python benchmarks/kernel_breakdown.py RUN_DIR [--repeats 3]

The kernel is timed (thread CPU time, one core) on two workloads: the run's last checkpointed
population in its own maze and arrangements (what `coordinator bench --run` measures, K_run) and
the bench's 200 random genomes (K).  Each is run with t_max cut to 8, 16, 32 and 64 steps and
uncut, which changes the steps per episode while the episodes stay the same; a least-squares fit
of time = a x agent-steps + b x episodes then gives the cost of one agent-step (a) and of one
episode's own work (b: loading the genome into a lane, placing tokens, scoring, the episode's
end).  The same fit is repeated on a variant of the kernel that skips copying the 360 genes into
the lane (its episodes are wrong; it only times what that copy costs).  K_run / K is then
explained as (per-step cost ratio) x (1 + b / (a x steps per episode)).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TMAX = (8, 16, 32, 64, None)
COPY = "        st[(GENOME0 + q) * L + lane] = g[q]\n"


def measure(root: str, run_dir: str, repeats: int) -> dict:
    """The fits for both workloads, with the `common` package found under `root`."""
    sys.path.insert(0, root)
    import numpy as np

    import common.model.kernel as K
    from common.model.evaluate import evaluate_population
    from common.model.params import ModelParams
    from common.model.warmup import warm_kernel
    from coordinator.bench import _workload, run_workload

    _, gen, run_items = run_workload(run_dir)
    bg, barr = _workload()
    bench_items = [(bg, barr, None, ModelParams())]  # the bench: the built-in maze and default parameters
    warm_kernel()
    episodes = [0]
    inner = K.run_population

    def counting(*a, **kw):
        r = inner(*a, **kw)
        episodes[0] += r[1]
        return r

    K.run_population = counting
    out = {}
    for name, items in (("run", run_items), ("bench", bench_items)):
        rows = []
        for t_max in TMAX:
            best = None
            for _ in range(repeats):
                episodes[0], steps = 0, 0
                t0 = time.thread_time()
                for g, arr, mz, model in items:
                    if t_max is not None:
                        model = dataclasses.replace(model, t_max=t_max)
                    steps += evaluate_population(g, arr, mz, model)[1]
                dt = time.thread_time() - t0
                if best is None or dt < best[2]:
                    best = (steps, episodes[0], dt)
            rows.append(best)
        A = np.array([[s, e] for s, e, _ in rows], dtype=float)
        y = np.array([d for _, _, d in rows])
        (a, b), *_ = np.linalg.lstsq(A, y, rcond=None)
        s, e, d = rows[-1]
        out[name] = {"rate": s / d, "steps_per_episode": s / e, "ns_per_step": a * 1e9, "ns_per_episode": b * 1e9,
                     "fit_residual": float(np.max(np.abs(A @ np.array([a, b]) / y - 1)))}
    out["generation"] = int(gen)
    return out


def variant_root(tmp: Path) -> str:
    """A copy of the sources whose kernel skips the genome copy (for timing only)."""
    from kernel_ab import working_tree  # this folder is on the path: the script's own

    working_tree(tmp)
    k = tmp / "common" / "model" / "kernel.py"
    text = k.read_text()
    if text.count(COPY) != 1:
        sys.exit("kernel_breakdown: the genome copy line of kernel._load was not found; update COPY")
    k.write_text(text.replace(COPY, "        pass\n"))
    return str(tmp)


def child(root: str, run_dir: str, repeats: int) -> dict:
    res = subprocess.run([sys.executable, __file__, run_dir, "--repeats", str(repeats), "--_root", root],
                         capture_output=True, text=True, env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})
    if res.returncode != 0:
        sys.exit(res.stderr[-3000:])
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--_root", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a._root:
        print(json.dumps(measure(a._root, a.run_dir, a.repeats)))
        return
    real = child(str(ROOT), a.run_dir, a.repeats)
    with tempfile.TemporaryDirectory() as tmp:
        nocopy = child(variant_root(Path(tmp)), a.run_dir, a.repeats)
    print(f"kernel, 1 core (thread CPU time), best of {a.repeats}; the run's population is generation {real['generation']}")
    print("| workload | agent-steps/s | steps per episode | ns per agent-step | ns per episode | "
          "of which the genome copy | episode cost in steps |")
    print("|---|---|---|---|---|---|---|")
    for name in ("run", "bench"):
        r, v = real[name], nocopy[name]
        print(f"| {name} | {r['rate'] / 1e6:.2f} M | {r['steps_per_episode']:.1f} | {r['ns_per_step']:.1f} | "
              f"{r['ns_per_episode']:.0f} | {r['ns_per_episode'] - v['ns_per_episode']:.0f} | "
              f"{r['ns_per_episode'] / r['ns_per_step']:.1f} |")
    r, b = real["run"], real["bench"]
    step_ratio = b["ns_per_step"] / r["ns_per_step"]
    episode_share = r["ns_per_episode"] / (r["ns_per_step"] * r["steps_per_episode"] + r["ns_per_episode"])
    bench_share = b["ns_per_episode"] / (b["ns_per_step"] * b["steps_per_episode"] + b["ns_per_episode"])
    print(f"K_run / K = {r['rate'] / b['rate']:.3f}: per-step cost ratio {step_ratio:.3f}, the run's episode "
          f"work {100 * episode_share:.1f} % of its time (the bench's {100 * bench_share:.1f} %); "
          f"largest fit residual {100 * max(r['fit_residual'], b['fit_residual']):.1f} %")


if __name__ == "__main__":
    main()
