#!/usr/bin/env bash
# Regenerate the runs, analyses and figures behind docs/REPLICATION.md, from scratch.
#   bash benchmarks/replicate.sh            # seed 1 (the report's main run), seed 2, and the token experiment
# Each paper-scale run takes about 9 minutes on the 2-core test machine, its analysis under a minute.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs}
run() {  # name seed [extra flags]
  local name=$1 seed=$2; shift 2
  [ -f "$OUT/$name-$seed/checkpoint.npz" ] && [ -f "$OUT/$name-$seed/best/gen_01500.npz" ] || {
    rm -rf "$OUT/$name-$seed"
    coordinator run --name "$name" --seed "$seed" --out "$OUT" --quiet --jsonl "$@" > "$OUT/$name-$seed.jsonl"
  }
  coordinator analyze "$OUT/$name-$seed" --quiet
  python benchmarks/replication_summary.py "$OUT/$name-$seed" > "$OUT/$name-$seed.summary.json"
}
mkdir -p "$OUT"
run tmaze 1
run tmaze 2
run apart 1 --maze benchmarks/mazes/tokens-apart.maze
mkdir -p docs/img
for f in fig3_history fig4_traces fig5_default fig6_single fig7_task3 fig8_basins fig9_choice; do
  cp "$OUT/tmaze-1/analysis/$f.png" docs/img/
done

cp "$OUT/tmaze-2/analysis/fig9_choice.png" docs/img/fig9_choice_seed2.png
cp "$OUT/tmaze-2/analysis/fig7_task3.png" docs/img/fig7_task3_seed2.png
echo "summaries: $OUT/*.summary.json; figures: docs/img/"
