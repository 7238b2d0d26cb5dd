"""The numbers behind docs/REPLICATION.md's table of claims, from a run directory that
`coordinator analyze` has processed.

    python benchmarks/replication_summary.py runs/tmaze-1 [--json]
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def max_total(run: Path) -> int:
    """The best fitness there is in the run's own settings (ModelParams.max_total)."""
    from coordinator.ga.rundir import RunDir

    spec = RunDir.open(run).spec
    return spec.model.max_total(spec.ga.trials)


def load(run: Path) -> dict:
    an = run / "analysis"
    hist = list(csv.DictReader(open(run / "history.csv")))
    default = {}
    for r in csv.DictReader(open(an / "default.csv")):
        default.setdefault(r["agent"], []).append([float(r["noise"]), float(r["p_none"]), float(r["p_left"]), float(r["p_right"])])
    single = {}
    for r in csv.DictReader(open(an / "single.csv")):
        single.setdefault(r["agent"], []).append([int(r["task"]), float(r["noise"]), int(r["position"]),
                                                  float(r["p_none"]), float(r["p_left"]), float(r["p_right"])])
    t3 = np.load(an / "task3.npz")
    basins = np.load(an / "basins.npz")
    return {"hist": hist, "default": {k: np.array(v) for k, v in default.items()},
            "single": {k: np.array(v) for k, v in single.items()}, "task3": t3, "basins": basins}


def summarize(run: Path) -> dict:
    d = load(run)
    out: dict = {}
    h = d["hist"]
    best = np.array([int(r["best_total"]) for r in h])
    mean = np.array([float(r["mean_total"]) for r in h])
    marks = [g for g in (1, 10, 50, 100, 500, 1000, len(h)) if g <= len(h)]
    out["history"] = {g: {"best_total": int(best[g - 1]), "mean_total": round(float(mean[g - 1]), 1),
                          "best_running_max": int(best[:g].max())} for g in marks}
    top = max_total(run)
    out["first_generation_at_max"] = int(np.argmax(best >= top) + 1) if (best >= top).any() else None
    agents = list(d["default"])
    out["agents"] = agents
    levels = d["task3"]["levels"]
    for k, a in enumerate(agents):
        A = {}
        dd = d["default"][a]
        A["default_p_right_by_noise"] = {f"{e:g}": round(p, 2) for e, p in zip(dd[:, 0], dd[:, 3])}
        A["default_p_left_by_noise"] = {f"{e:g}": round(p, 2) for e, p in zip(dd[:, 0], dd[:, 2])}
        s = d["single"][a]
        for task, col, opp in ((1, 4, 5), (2, 5, 4)):
            rows = s[(s[:, 0] == task) & (s[:, 1] == 0)]
            correct = rows[rows[:, col] == 1, 2].astype(int).tolist()
            opposite = rows[rows[:, opp] == 1, 2].astype(int).tolist()
            none = rows[rows[:, 3] == 1, 2].astype(int).tolist()
            A[f"task{task}_noise0"] = {"correct": correct, "opposite": opposite, "none": none}
            noisy = s[(s[:, 0] == task) & (s[:, 1] > 0)]
            base = {int(r[2]): r[col] for r in rows}
            changed = sorted({int(r[2]) for r in noisy if abs(r[col] - base[int(r[2])]) >= 0.1})
            A[f"task{task}_positions_changed_by_noise"] = changed
            A[f"task{task}_p_correct_by_noise"] = {f"{e:g}": round(float(s[(s[:, 0] == task) & (s[:, 1] == e), col].mean()), 3)
                                                   for e in sorted(set(s[:, 1]))}
        p3 = d["task3"][f"p_{k}"]  # (levels, L, R, 3)
        PL, PR = np.meshgrid(np.arange(1, 31), np.arange(1, 31), indexing="ij")
        dist = PR - PL
        for li, e in enumerate(levels):
            p = p3[li]
            first_right = dist > 0  # R has the larger Position: the agent meets it first
            first_left = dist < 0
            follow = np.concatenate([p[first_right][:, 2], p[first_left][:, 1]]).mean()
            order = p[first_right][:, 2].mean() - p[first_left][:, 2].mean()
            near = np.abs(dist) <= 8
            far = ~near & (dist != 0)
            A[f"task3_e{e:g}"] = {
                "p_left_right_none": [round(float(p[..., 1].mean()), 3), round(float(p[..., 2].mean()), 3),
                                      round(float(p[..., 0].mean()), 3)],
                "p_follows_first_token": round(float(follow), 3),
                "order_effect_p_right": round(float(order), 3),
                "p_left_near_abs_d_le_8": round(float(p[near][:, 1].mean()), 3),
                "p_left_far": round(float(p[far][:, 1].mean()), 3),
            }
        out[a] = A
    b = d["basins"]
    titles = [str(t) for t in b["titles"]]
    bas = {}
    for i, t in enumerate(titles):
        j = b[f"judgment_{i}"]
        edges = (j[1:, :] != j[:-1, :]).sum() + (j[:, 1:] != j[:, :-1]).sum()
        total = (j.shape[0] - 1) * j.shape[1] + j.shape[0] * (j.shape[1] - 1)
        bas[t] = {"boundary_fraction": round(float(edges / total), 3),
                  "regions": int(_regions(j)), "judgments": sorted(int(v) for v in np.unique(j))}
    out["basins"] = bas
    return out


def _regions(j: np.ndarray) -> int:
    """Connected regions (4-neighbour) of equal judgment."""
    seen = np.zeros(j.shape, bool)
    n = 0
    for s in zip(*np.nonzero(~seen)):
        if seen[s]:
            continue
        n += 1
        stack = [s]
        seen[s] = True
        while stack:
            r, c = stack.pop()
            for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                q = (r + dr, c + dc)
                if 0 <= q[0] < j.shape[0] and 0 <= q[1] < j.shape[1] and not seen[q] and j[q] == j[r, c]:
                    seen[q] = True
                    stack.append(q)
    return n


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run")
    args = ap.parse_args()
    json.dump(summarize(Path(args.run)), sys.stdout, indent=1, default=str)
    print()
