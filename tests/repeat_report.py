"""The failures of `bash tests/run --repeat N`: each failing test with the runs it failed in.

    python tests/repeat_report.py REPORTS_DIR N     # REPORTS_DIR holds run-1.xml .. run-N.xml (pytest --junitxml)

Exits 0 when every run passed, else 1.  A run without a report (pytest did not get as far as
writing one) counts as a failure of the run itself.
"""
from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path


def failures(report: Path) -> list[tuple[str, str]]:
    """(test id, first line of its failure) of every failed or erroring test in one junit report."""
    out = []
    for case in ET.parse(report).getroot().iter("testcase"):
        for tag in ("failure", "error"):
            bad = case.find(tag)
            if bad is not None:
                name = f"{case.get('classname', '')}::{case.get('name', '')}"
                msg = (bad.get("message") or bad.text or "").strip().splitlines()
                out.append((name, msg[0][:200] if msg else tag))
    return out


def main(folder: Path, n: int) -> int:
    seen: dict[str, list[int]] = defaultdict(list)
    first: dict[str, str] = {}
    missing = []
    for i in range(1, n + 1):
        report = folder / f"run-{i}.xml"
        if not report.exists():
            missing.append(i)
            continue
        for name, msg in failures(report):
            seen[name].append(i)
            first.setdefault(name, msg)
    for i in missing:
        print(f"run {i}: no report (see {folder / f'run-{i}.log'})")
    for name, runs in sorted(seen.items(), key=lambda kv: -len(kv[1])):
        print(f"FAILED {len(runs)} of {n}: {name} (runs {', '.join(map(str, runs))}): {first[name]}")
    if not seen and not missing:
        print(f"tests/run --repeat {n}: every run passed")
    print(f"logs and reports: {folder}")
    return 1 if seen or missing else 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]), int(sys.argv[2])))
