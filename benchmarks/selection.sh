#!/usr/bin/env bash
# Regenerate everything behind docs/REPLICATION.md's selection-screening sections, resuming what is there.
#   bash benchmarks/selection.sh
# 1. the screening (studies/selection.toml: 12 cells x 8 seeds x 300 generations); its finished runs are
#    kept in docs/study/selection/runs and restored; the cells `bar` and `bar-arrival` are the readings
#    screening's runs (same specs), restored from docs/study/readings/runs, never computed again;
# 2. its tables (benchmarks/reconstruction_tables.py), copied to docs/study/selection/.
# A full study follows only if the screening's choice rule names a cell (docs/study/selection/choice.txt).
set -euo pipefail
cd "$(dirname "$0")/.."
python benchmarks/keep_study.py studies/selection --restore
python benchmarks/keep_study.py studies/selection --restore --kept docs/study/readings/runs \
    --only 'bar-[0-9]*' --only 'bar-arrival-[0-9]*'
coordinator study studies/selection.toml --quiet "$@"
python benchmarks/keep_study.py studies/selection --skip 'bar-[0-9]*' --skip 'bar-arrival-[0-9]*'   # kept in readings/
python benchmarks/reconstruction_tables.py studies/selection --copy docs/study/selection > studies/selection/tables.md
echo "tables: studies/selection/tables.md, docs/study/selection/"
