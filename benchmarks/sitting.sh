#!/usr/bin/env bash
# Every figure of docs/PERFORMANCE.md's table "What a user gets", in one go (about 30 minutes on the
# 2-core AMD EPYC machine of 2026-12-24, with the 30-seed study as STUDY=1 about 40 minutes more),
# so that they share one machine state.
#   bash benchmarks/sitting.sh [OUT_DIR]      (OUT_DIR: scratch space, default a temporary directory)
# BEFORE (default c7df3b2, the code at the start of issue 35) is measured beside this code where the
# table has a "before" column.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
case $PY in /*) ;; */*) PY="$PWD/$PY" ;; esac
OUT=${1:-$(mktemp -d)}
BEFORE=${BEFORE:-c7df3b2}
date -u
"$PY" benchmarks/first_start.py                                  # the first start and the paper-scale run
"$PY" benchmarks/first_start.py --rev "$BEFORE" --generations 3  # the first start before
rm -rf "$OUT/paper"
/usr/bin/time -v "$PY" -m coordinator run --out "$OUT/paper" --quiet 2>&1 | grep -E "^run |Elapsed|Maximum resident"
cmp "$OUT/paper/tmaze-1/history.csv" docs/study/reconstruction-full/runs/s3c60-bar-1/history.csv \
  && echo "history identical to the kept study's seed-1 run"
"$PY" benchmarks/pool_ceiling.py
"$PY" benchmarks/run_ab.py --rev "$BEFORE" --rounds 3 --generations 60 --maze stem3-climb60-bar | tail -4
"$PY" benchmarks/run_ab.py --rev "$BEFORE" --rounds 2 --generations 300 --maze stem3-climb60-bar -- --t-max 5 | tail -4
"$PY" benchmarks/run_ab.py --rev dcb1f38 --rounds 3 --generations 60 --maze stem3-climb60-bar | tail -4   # issue 37
"$PY" benchmarks/run_ab.py --rev dcb1f38 --rounds 6 --generations 300 --maze stem3-climb60-bar -- --t-max 5 | tail -4
"$PY" benchmarks/keyed.py --generations 300 | tail -4                                                   # issue 36
"$PY" benchmarks/kernel_ab.py --rev 31092ce --run "$OUT/paper/tmaze-1" --rounds 5 | tail -4
"$PY" benchmarks/cpu_by_thread.py --generations 100 -- --maze stem3-climb60-bar | tail -20
if [ "${STUDY:-0}" = 1 ]; then
  rm -rf "$OUT/default-30"
  /usr/bin/time -v "$PY" -m coordinator study studies/default-30.toml --out "$OUT/default-30" --quiet 2>&1 \
    | grep -E "^study |Elapsed|Maximum resident"
  "$PY" benchmarks/compare_runs.py "$OUT/default-30/runs" docs/study/reconstruction-full/runs | tail -1
  "$PY" benchmarks/compare_runs.py "$OUT/default-30/runs" docs/study/default-30/runs | tail -1
  "$PY" benchmarks/compare_metrics.py "$OUT/default-30/metrics.csv" docs/study/default-30/metrics.csv
fi
