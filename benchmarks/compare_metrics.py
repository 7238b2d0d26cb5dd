"""Whether two studies' metrics.csv agree on the runs they share (same cell, seed, generation).

    python benchmarks/compare_metrics.py docs/study/metrics.csv docs/study/paper/metrics.csv

Prints the rows compared and how many differ in any measured column both files have (not
`agent`, which names the agent rules of the study that chose a row, and the rules changed): the
same runs, computed by other code, on other machines or with another lane count, must agree in
every one.
"""
from __future__ import annotations

import argparse
import csv
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a")
    ap.add_argument("b")
    args = ap.parse_args(argv)
    a, b = (list(csv.DictReader(open(p))) for p in (args.a, args.b))
    cols = [c for c in a[0] if c in b[0] and c != "agent"]
    key = lambda r: (r["cell"], r["seed"], r["generation"])  # noqa: E731
    ia, ib = {key(r): r for r in a}, {key(r): r for r in b}
    shared = sorted(set(ia) & set(ib))
    differ = [k for k in shared if any(ia[k][c] != ib[k][c] for c in cols)]
    print(f"{len(shared)} rows in both ({len(a)} and {len(b)} in all), compared on {', '.join(cols)}: "
          f"{len(differ)} differ")
    for k in differ[:10]:
        print("  differs:", k)
    return 1 if differ or not shared else 0


if __name__ == "__main__":
    sys.exit(main())
