"""The tables of docs/REPLICATION.md, in Markdown, from a finished study directory.

    python benchmarks/replication_tables.py studies/paper
"""
from __future__ import annotations

import csv
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coordinator.study.claims import CLAIMS, RULES_V1  # noqa: E402
from replication_summary import max_total  # noqa: E402


def main(study: Path) -> None:
    """The 10-seed paper study's tables; a study made before the rule revision (claims.csv
    without agent1_rule) is printed with the rules it was judged by (RULES_V1)."""
    claims = list(csv.DictReader(open(study / "claims.csv")))
    old = "agent1_rule" not in claims[0]
    claims = [x for x in claims if old or x["agent1_rule"] in ("-", "generation:100")]
    cells = list(dict.fromkeys(r["cell"] for r in claims))
    print("| claim | rule (per run) | " + " | ".join(cells) + " |")
    print("|---|---|" + "---|" * len(cells))
    for c in CLAIMS:
        if not any(x["claim"] == c.id for x in claims):
            continue
        row = [f"**{c.id}** {c.text}", RULES_V1.get(c.id, c.rule) if old else c.rule]
        for cell in cells:
            r = next(x for x in claims if x["cell"] == cell and x["claim"] == c.id)
            row.append(f"{r['holds']}/{r['runs']} [{float(r['wilson_lo']):.2f}, {float(r['wilson_hi']):.2f}] "
                       f"{r['verdict']}")
        print("| " + " | ".join(row) + " |")
    print()
    metrics = list(csv.DictReader(open(study / "metrics.csv")))
    runs = list(csv.DictReader(open(study / "run_claims.csv")))
    print("| run | Agent 1 (gen) | its class, accuracy | Agent 2 class, first-token fraction | first gen at max |")
    print("|---|---|---|---|---|")
    for r in runs:
        rows = [m for m in metrics if m["cell"] == r["cell"] and m["seed"] == r["seed"]]
        a1 = next(m for m in rows if "agent1" in m["agent"])
        a2 = next(m for m in rows if "agent2" in m["agent"])
        run = study / "runs" / f"{r['cell']}-{r['seed']}"
        hist = list(csv.DictReader(open(run / "history.csv")))
        top = max_total(run)
        first = next((h["generation"] for h in hist if int(h["best_total"]) >= top), "never")
        print(f"| {r['cell']}-{r['seed']} | {r['agent1']} | {a1['strategy']}, {float(a1['single_accuracy']):.2f} | "
              f"{a2['strategy']}, {float(a2['first_token_fraction']):.2f} | {first} |")
    print()
    from coordinator.study.fingerprint import load_fingerprints

    print("| run | Agent 2: C11 spread of steps + Position over task 1 (0 = the same at every Position) |")
    print("|---|---|")
    for r in runs:
        fp = load_fingerprints(study / "runs" / f"{r['cell']}-{r['seed']}")
        a2 = fp["fingerprints"][fp["agent2"]]
        sp = a2.single_steps[0] + np.arange(1, a2.positions + 1)
        print(f"| {r['cell']}-{r['seed']} | {int(sp.max() - sp.min())} |")
    print()
    for cell in cells:
        every = Counter(m["strategy"] for m in metrics if m["cell"] == cell)
        print(f"{cell}: classes of all {sum(every.values())} measured genomes {dict(every)}")
    for cell in cells:
        finals = Counter(next(m for m in metrics if m["cell"] == cell and m["seed"] == r["seed"] and "agent2" in m["agent"])
                         ["strategy"] for r in runs if r["cell"] == cell)
        print(f"{cell}: Agent 2 classes {dict(finals)}")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "studies/paper"))
