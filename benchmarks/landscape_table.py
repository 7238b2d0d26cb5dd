"""Print docs/REPLICATION.md's landscape table from docs/study/landscape/*.json (made by
benchmarks/landscape.sh): for each reading, maze and initial range, the one-sided agent's best
score, the paper's Agent 1's best possible score (Fig. 6) and the landscape of random genomes.

    python benchmarks/landscape_table.py [DIR]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


def main(folder: str = "docs/study/landscape") -> None:
    files = sorted(Path(folder).glob("*.json"))
    if not files:
        raise SystemExit(f"no landscape files in {folder} (bash benchmarks/landscape.sh)")
    runs = [json.loads(f.read_text()) for f in files]
    print("| gate | crashes | maze | initial weights | genomes | one-sided agents | best one-sided total | "
          "paper's Agent 1 at most: no crash (none trials at a wall) | median | 99.9 % quantile | best | best not one-sided | "
          ">= 3500 | >= 2900 |")
    print("|" + "---|" * 14)
    order = [(x["gate"], x["crashes"]) for x in runs[0]["readings"]]
    for reading in order:
        for r in runs:
            x = next(x for x in r["readings"] if (x["gate"], x["crashes"]) == reading)
            a1, one = x["paper_agent1"], r["one_sided"]
            print(f"| {x['gate']} | {x['crashes']} | {r['maze']} | U(-{r['init_weight']:g}, {r['init_weight']:g}) | "
                  f"{r['genomes']:,} | {one['count']:,} ({100 * one['fraction']:.2f} %) | {x['one_sided_best']} | "
                  f"{a1['no_crash']:g} ({a1['wall']:g}) | {x['quantiles']['0.5']:g} | {x['quantiles']['0.999']:g} | "
                  f"{x['best']} | {x['best_not_one_sided']} | {100 * x['fraction_at_least_3500']:.3f} % | "
                  f"{100 * x['fraction_at_least_2900']:.3f} % |")
    secs = sum(r["seconds"] for r in runs)
    steps = sum(r["agent_steps"] for r in runs)
    print(f"\n{len(runs)} landscapes, {steps:,} agent-steps in {secs:.0f} s")
    print("\n" + screening_cells(runs))


def favoured(x: dict) -> bool:
    """The rule fixed in docs/REPLICATION.md ("Which cells the screening runs"): the paper's
    Agent 1's best possible score with no crash is above both the best one-sided total and the
    best total of any random genome."""
    a1 = x["paper_agent1"]["no_crash"]
    return a1 > (x["one_sided_best"] if x["one_sided_best"] is not None else float("-inf")) and a1 > x["best"]


FOUR = [("each-positive", "per-step"), ("each-positive", "per-contact"), ("each-arrival", "per-step"),
        ("each-arrival", "per-contact")]


def screening_cells(runs: list[dict]) -> str:
    """The screening's cells by that rule, in its order: the four readings (then sum-positive
    where favoured) in each maze and initial range where some reading is favoured, bar before
    side and 0.3 before 1.0, the first 12; if none is, the four in both mazes at 0.3."""
    order = sorted(runs, key=lambda r: (r["maze"] != "stem3-climb60-bar", r["init_weight"]))
    lines = []
    for r in order:
        fav = [(x["gate"], x["crashes"]) for x in r["readings"] if favoured(x)]
        lines.append(f"{r['maze']}, initial weights {r['init_weight']:g}: favoured: {', '.join('/'.join(f) for f in fav) or 'none'}")
    cells = []
    for r in order:
        fav = [(x["gate"], x["crashes"]) for x in r["readings"] if favoured(x)]
        if fav:
            cells += [(r["maze"], r["init_weight"], g, c) for g, c in FOUR]
            cells += [(r["maze"], r["init_weight"], g, c) for g, c in fav if g == "sum-positive"]
    if not cells:
        lines.append("no reading is favoured anywhere: the four readings in both mazes at initial weights 0.3")
        cells = [(m, 0.3, g, c) for m in ("stem3-climb60-bar", "stem3-climb60-side") for g, c in FOUR]
    lines += [f"cell: {m} w{w:g} {g} {c}" for m, w, g, c in cells[:12]]
    return "\n".join(lines)


if __name__ == "__main__":
    main(*sys.argv[1:])
