"""docs/REPLICATION.md's first table: every claim's verdict in every study (cell), from the studies'
claims.csv files (Agent-1 claims for the paper's Agent 1, generation 100).

    python benchmarks/verdicts.py [LABEL=STUDY_DIR[:CELL,...] ...]

Without arguments: the kept studies of docs/study/. A cell shows runs where the claim holds / runs
and the verdict: R reproduced, N not reproduced, ? undecided (the rule of docs/REPLICATION.md).
"""
from __future__ import annotations

import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from coordinator.study.claims import CLAIMS  # noqa: E402

STUDIES = [  # (label, directory, cells or None: every cell), in the order of the page
    ("stem5-climb53-pair, 10 x 1500 (reconstruction rules)", "docs/study/paper", ["default"]),
    ("s3c60-bar, 20 x 1500 (reconstruction rules)", "docs/study/reconstruction-full", None),
    ("s3c60-bar, 20 x 1500 (readings rules)", "docs/study/reconstruction-full-readings", None),
    # the same cell with 10 seeds more (issue 35's measurement of a study; seeds 1-20 are the runs above)
    ("s3c60-bar, 30 x 1500 (reconstruction rules)", "docs/study/default-30", None),
    ("screening 8 x 300", "docs/study/readings", None),  # the readings screening (readings rules), by cell
    # the selection screening (readings rules); its cells bar and bar-arrival are the readings screening's runs
    ("selection 8 x 300", "docs/study/selection", ["bar-e2", "bar-e100", "bar-arrival-e2", "bar-arrival-e100", "bar-pg",
                                                   "bar-pg-e2", "bar-pg-e100", "bar-arrival-pg", "bar-arrival-pg-e2",
                                                   "bar-arrival-pg-e100"]),
]
MARK = {"reproduced": "R", "not reproduced": "N"}


def columns(studies):
    cols = []
    for label, folder, cells in studies:
        path = Path(folder) / "claims.csv"
        if not path.exists():
            continue
        rows = [r for r in csv.DictReader(open(path)) if r.get("agent1_rule", "generation:100") in ("-", "generation:100")]
        names = cells or list(dict.fromkeys(r["cell"] for r in rows))
        for cell in names:
            got = {r["claim"]: r for r in rows if r["cell"] == cell}
            if got:
                cols.append((f"{label}: {cell}" if len(names) > 1 else label, got))
    return cols


def main(argv: list[str]) -> None:
    studies = STUDIES
    if argv:
        studies = []
        for a in argv:
            label, _, rest = a.partition("=")
            folder, _, cells = rest.partition(":")
            studies.append((label, folder, cells.split(",") if cells else None))
    cols = columns(studies)
    print("| claim | " + " | ".join(c for c, _ in cols) + " |")
    print("|---|" + "---|" * len(cols))
    for c in CLAIMS:
        cells = []
        for _, got in cols:
            r = got.get(c.id)
            cells.append("-" if r is None else f"{r['holds']}/{r['runs']} {MARK.get(r['verdict'], '?')}")
        print(f"| **{c.id}** {c.text} | " + " | ".join(cells) + " |")
    counts = [sum(r["verdict"] == "reproduced" for r in got.values()) for _, got in cols]
    print("| claims reproduced | " + " | ".join(f"**{n}**" for n in counts) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
