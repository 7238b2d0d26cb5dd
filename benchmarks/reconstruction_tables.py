"""The tables and figures of docs/REPLICATION.md's "What each reconstruction choice decides", from
a finished study directory (its claims.csv, screening.csv, run_claims.csv and run directories).

    python benchmarks/reconstruction_tables.py studies/reconstruction [--img docs/img] [--copy docs/study/reconstruction] [--runs]
    python benchmarks/reconstruction_tables.py docs/study/reconstruction-full --runs   # from the kept copy

With --runs, also a table of every run.

Prints Markdown; with --img, draws recon_forest.png (one panel per cell) and recon_gen100.png
(generation-100 best totals against the paper's about 2,900); with --copy, copies the CSVs.
"""
from __future__ import annotations

import argparse
import csv
import shutil
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coordinator.study.claims import AGENT1_CLAIMS, CLAIMS  # noqa: E402
from coordinator.study.report import PAPER_AGENT1_TOTAL  # noqa: E402

CSVS = ("claims.csv", "run_claims.csv", "metrics.csv", "screening.csv", "choice.txt", "pace.csv")


def _rows(path: Path) -> list[dict]:
    return list(csv.DictReader(open(path)))


def main(study: Path, img: Path | None, copy: Path | None, per_run: bool = False) -> None:
    claims, screen = _rows(study / "claims.csv"), _rows(study / "screening.csv")
    cells = [s["cell"] for s in screen]
    rules = list(dict.fromkeys(r["agent1_rule"] for r in claims if r["agent1_rule"] != "-"))
    print("| cell | maze | every check holds | runs | best total, gen 1: median [min, max] | gen 100 | "
          "runs at the maximum (first gen, median) | claims reproduced (" + " / ".join(rules) + ") |")
    print("|---|---|---|---|---|---|---|---|")
    for s in screen:
        print(f"| {s['cell']} | {s['maze']} | {'yes' if s['checks_hold'] == '1' else 'no'} | {s['runs']} | "
              f"{s['gen1_median']} [{s['gen1_min']}, {s['gen1_max']}] | "
              f"{s['gen100_median']} [{s['gen100_min']}, {s['gen100_max']}] | "
              f"{s['reached_max']} ({s['first_max_median'] or '-'}) | {s['reproduced']} / {s['reproduced_second']} |")
    print(f"\nThe choice rule's cell: **{(study / 'choice.txt').read_text().strip()}**\n")
    cols = [(c.id, "-" if c.id not in AGENT1_CLAIMS else rules[0]) for c in CLAIMS] + \
        [(c, rules[1]) for c in AGENT1_CLAIMS if len(rules) > 1]
    text = {c.id: c.text for c in CLAIMS}
    print("| claim | " + " | ".join(cells) + " |")
    print("|---|" + "---|" * len(cells))
    for cid, rule in cols:
        row = [f"**{cid}** {text[cid]}" + ("" if rule == "-" else f" [{rule}]")]
        for cell in cells:
            r = next(x for x in claims if x["cell"] == cell and x["claim"] == cid and x["agent1_rule"] == rule)
            mark = {"reproduced": "**R**", "not reproduced": "N"}.get(r["verdict"], "?")
            row.append(f"{r['holds']}/{r['runs']} [{float(r['wilson_lo']):.2f}, {float(r['wilson_hi']):.2f}] {mark}")
        print("| " + " | ".join(row) + " |")
    never = [f"{cid}" + ("" if rule == "-" else f" [{rule}]") for cid, rule in cols
             if not any(x["verdict"] == "reproduced" for x in claims if x["claim"] == cid and x["agent1_rule"] == rule)]
    print(f"\nReproduced in no cell: {', '.join(never) or 'none'}")
    runs = _rows(study / "run_claims.csv")
    print("\n| cell | runs where a claim holds, by claim (" + ", ".join(
        c if a == "-" or a == rules[0] else f"{c}@{a}" for c, a in cols) + ") |")
    for cell in cells:
        rs = [r for r in runs if r["cell"] == cell]
        keys = [c if a == "-" or a == rules[0] else f"{c}@{a}" for c, a in cols]
        print(f"| {cell} | " + " ".join(str(sum(int(r[k]) for r in rs)) for k in keys) + " |")
    _diagnostics(study, cells)
    _pace(study, cells)
    if per_run:
        _per_run(study, runs, [c.id for c in CLAIMS], rules)
    if img is not None:
        _figures(study, claims, screen, cols, cells, img)
    if copy is not None:
        copy.mkdir(parents=True, exist_ok=True)
        for name in CSVS:
            if (study / name).exists():  # (pace.csv: studies tabled since issue 38)
                shutil.copy(study / name, copy / name)


def _pace(study: Path, cells: list[str]) -> None:
    """The pace of evolution per cell (pace.csv): the runs whose best reaches 95 % of the maximum,
    the median first generation it does (a run that never does counts as later than any), each
    run's, and the best total at generation 100."""
    if not (study / "pace.csv").exists():
        return
    from coordinator.study.report import median_generation

    rows = _rows(study / "pace.csv")
    print("\n| cell | runs at 95 % of the maximum | first generation at 95 %: median | by seed | "
          "best total at generation 100: median [min, max] |")
    print("|---|---|---|---|---|")
    for cell in cells:
        rs = sorted((r for r in rows if r["cell"] == cell), key=lambda r: int(r["seed"]))
        if not rs:
            continue
        first = [None if r["first_95"] == "never" else int(r["first_95"]) for r in rs]
        g100 = [int(r["best_gen100"]) for r in rs]
        print(f"| {cell} | {sum(f is not None for f in first)} of {len(rs)} | {median_generation(first)} | "
              f"{', '.join(r['first_95'] for r in rs)} | {np.median(g100):.0f} [{min(g100)}, {max(g100)}] |")
    near = [int(r["best_gen100"]) for r in rows if r["cell"] in cells]
    lo, hi = 0.9 * PAPER_AGENT1_TOTAL, 1.1 * PAPER_AGENT1_TOTAL
    print(f"\nRuns whose best total at generation 100 lies within 10 % of the paper's Agent 1 ({lo:.0f}-{hi:.0f}): "
          f"{sum(lo <= v <= hi for v in near)} of {len(near)}; strictly between 2000 and 3500: "
          f"{sum(2000 < v < 3500 for v in near)}; between 3500 and 4500: {sum(3500 < v < 4500 for v in near)}")


def _per_run(study: Path, runs: list[dict], claim_ids: list[str], rules: list[str]) -> None:
    """One row per run: its agents' best totals and classes, when it first reached the maximum
    (its history) and the claims that hold for it."""
    from replication_summary import max_total

    metrics = {(m["cell"], int(m["seed"]), int(m["generation"])): m for m in _rows(study / "metrics.csv")}
    print("\n| run | Agent 1, gen 100: best, class | first-partial: generation, best, class | Agent 2 (last): "
          "best, class, accuracy | first generation at the maximum | claims that hold |")
    print("|---|---|---|---|---|---|")
    for r in runs:
        cell, seed = r["cell"], int(r["seed"])
        a1, alt, a2 = (metrics[(cell, seed, int(r[k]))] for k in ("agent1", "agent1_alt", "agent2"))
        run = study / "runs" / f"{cell}-{seed}"
        top = max_total(run)
        first = next((int(h["generation"]) for h in _rows(run / "history.csv") if int(h["best_total"]) >= top), None)
        held = [c for c in claim_ids if r.get(c) == "1"]
        held += [f"{c}@{rules[1]}" for c in AGENT1_CLAIMS if len(rules) > 1 and r.get(f"{c}@{rules[1]}") == "1"]
        print(f"| {cell}-{seed} | {a1['best_total']}, {a1['strategy']} | {r['agent1_alt']}, {alt['best_total']}, "
              f"{alt['strategy']} | {a2['best_total']}, {a2['strategy']}, {float(a2['single_accuracy']):.2f} | "
              f"{first or '-'} | {' '.join(held) or '-'} |")


def _diagnostics(study: Path, cells: list[str]) -> None:
    """What the agents of each cell are, for the reasons a claim does not hold: Agent 1's class
    (both rules), its single-token accuracy and crashes, the motor-output class (rule C13) of
    both agents, and Agent 2's C11 shares."""
    from collections import Counter

    from coordinator.study.dynamics import motor_class, same_share
    from coordinator.study.fingerprint import load_fingerprints

    print("\n| cell | Agent 1 classes (gen 100) | Agent 1 classes (first-partial) | Agent 1 accuracy, median "
          "| Agent 1 outputs (C13) | Agent 2 outputs | Agent 2 C11 share after sight / whole, median |")
    print("|---|---|---|---|---|---|---|")
    short = {"always-left": "L", "always-right": "R", "no-judgment": "0", "partial": "p",
             "follows-first-token": "F", "any-L-left": "A", "other": "o"}
    for cell in cells:
        saved = [load_fingerprints(d) for d in sorted((study / "runs").glob(f"{cell}-*"))
                 if d.name[len(cell) + 1:].isdigit()]
        saved = [s for s in saved if s is not None]
        if not saved:
            continue
        cls1 = Counter(short[s["fingerprints"][s["agent1"]].strategy()] for s in saved)
        cls1p = Counter(short[s["fingerprints"][s["agent1_alt"]].strategy()] for s in saved)
        acc = np.median([s["fingerprints"][s["agent1"]].single_accuracy() for s in saved])
        m1 = Counter(motor_class(s["dynamics"][s["agent1"]]["motor"])[0] for s in saved)
        m2 = Counter(motor_class(s["dynamics"][s["agent2"]]["motor"])[0] for s in saved)
        after = np.median([same_share(s["dynamics"][s["agent2"]]["after"]) for s in saved])
        whole = np.median([same_share(s["dynamics"][s["agent2"]]["whole"]) for s in saved])
        fmt = lambda c: " ".join(f"{k}{v}" for k, v in sorted(c.items()))
        print(f"| {cell} | {fmt(cls1)} | {fmt(cls1p)} | {acc:.2f} | {fmt(m1)} | {fmt(m2)} | {after:.2f} / {whole:.2f} |")
    print("\nclasses: L always-left, R always-right, 0 no judgment, p partial, F follows-first-token, "
          "A any-L-left, o other")


def _figures(study, claims, screen, cols, cells, img: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img.mkdir(parents=True, exist_ok=True)
    n = len(cells)
    ncol = 3
    nrow = (n + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(10, 0.22 * len(cols) * nrow + 1), squeeze=False,
                             sharex=True, sharey=True, layout="constrained")
    labels = [c + ("" if r == "-" else " [" + ("fp" if r == "first-partial" else "g100") + "]") for c, r in cols]
    for k, cell in enumerate(cells):
        ax = axes[k // ncol, k % ncol]
        for i, (cid, rule) in enumerate(cols):
            r = next(x for x in claims if x["cell"] == cell and x["claim"] == cid and x["agent1_rule"] == rule)
            if r["fraction"]:
                f, lo, hi = float(r["fraction"]), float(r["wilson_lo"]), float(r["wilson_hi"])
                colour = {"reproduced": "#2ca02c", "not reproduced": "#d62728"}.get(r["verdict"], "#7f7f7f")
                ax.errorbar(f, -i, xerr=[[f - lo], [hi - f]], fmt="o", ms=3, color=colour, capsize=1.5, lw=0.8)
        ax.axvline(0.5, color="#aaaaaa", lw=0.6, ls=":")
        ax.set_title(cell, fontsize=8, loc="left")
        ax.set_yticks([-i for i in range(len(cols))])
        ax.set_yticklabels(labels, fontsize=6)
        ax.set_xlim(-0.03, 1.03)
        ax.tick_params(axis="x", labelsize=7)
    for k in range(n, nrow * ncol):
        axes[k // ncol, k % ncol].axis("off")
    fig.supxlabel("fraction of runs where the claim holds (Wilson 95 %; green reproduced, red not)", fontsize=8)
    fig.savefig(img / "recon_forest.png", dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7.5, 3.2), layout="constrained")
    for k, cell in enumerate(cells):
        totals = []
        for d in sorted((study / "runs").glob(f"{cell}-*")):
            if not d.name[len(cell) + 1:].isdigit():
                continue
            h = np.genfromtxt(d / "history.csv", delimiter=",", names=True)
            at = h["best_total"][h["generation"] == 100]
            if at.size:
                totals.append(float(at[0]))
        jitter = np.linspace(-0.15, 0.15, len(totals)) if totals else []
        ax.plot(k + np.asarray(jitter), totals, "o", ms=4, alpha=0.8)
    ax.axhline(PAPER_AGENT1_TOTAL, color="#d62728", lw=1, ls="--", label="the paper's Agent 1, about 2,900")
    ax.set_xticks(range(n))
    ax.set_xticklabels(cells, rotation=35, ha="right", fontsize=7)
    ax.set_ylabel("best total at generation 100")
    ax.legend(frameon=False, fontsize=7, loc="lower left")
    fig.savefig(img / "recon_gen100.png", dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path, nargs="?", default=Path("studies/reconstruction"))
    ap.add_argument("--img", type=Path, default=None)
    ap.add_argument("--copy", type=Path, default=None)
    ap.add_argument("--runs", action="store_true", help="also a table of every run")
    a = ap.parse_args()
    main(a.study, a.img, a.copy, a.runs)
