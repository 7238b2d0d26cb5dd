#!/usr/bin/env bash
# The 30-seed paper-scale study of the default cell (studies/default-30.toml; issue 35 measures it
# whole, docs/REPLICATION.md reports its verdicts), resuming what is kept:
#   bash benchmarks/default30.sh
# Its seeds 1-20 are the 20-seed study's runs (the same cell: restored from
# docs/study/reconstruction-full/runs), 21-30 its own (docs/study/default-30/runs); what is missing
# is computed; its tables are copied to docs/study/default-30/.
set -euo pipefail
cd "$(dirname "$0")/.."
python benchmarks/keep_study.py studies/default-30 --restore --kept docs/study/reconstruction-full/runs
python benchmarks/keep_study.py studies/default-30 --restore
coordinator study studies/default-30.toml --quiet "$@"
python benchmarks/keep_study.py studies/default-30 --skip 's3c60-bar-[1-9]' --skip 's3c60-bar-1[0-9]' --skip 's3c60-bar-20'
python benchmarks/reconstruction_tables.py studies/default-30 --copy docs/study/default-30 > studies/default-30/tables.md
echo "tables: studies/default-30/tables.md, docs/study/default-30/"
