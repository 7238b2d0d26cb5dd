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


if __name__ == "__main__":
    main(*sys.argv[1:])
