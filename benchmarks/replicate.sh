#!/usr/bin/env bash
# Regenerate everything behind docs/REPLICATION.md, from scratch or resuming what is there.
#   bash benchmarks/replicate.sh
# 1. the study (studies/paper.toml: 10 seeds of the defaults, 5 of the ablation), about an hour
#    on the 2-core test machine; it resumes when run again;
# 2. the paper's figures for one run of it (seed 1), in its own analysis directory;
# 3. the token-geometry experiment (one run in benchmarks/mazes/tokens-apart.maze), analysed in
#    its own maze.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs}
coordinator study studies/paper.toml --quiet
coordinator analyze studies/paper/runs/default-1 --quiet
python benchmarks/replication_summary.py studies/paper/runs/default-1 > studies/paper/default-1.summary.json
mkdir -p "$OUT"
if [ ! -f "$OUT/apart-1/best/gen_01500.npz" ]; then
  rm -rf "$OUT/apart-1"
  coordinator run --name apart --seed 1 --out "$OUT" --quiet --maze benchmarks/mazes/tokens-apart.maze
fi
coordinator analyze "$OUT/apart-1" --quiet
python benchmarks/replication_summary.py "$OUT/apart-1" > "$OUT/apart-1.summary.json"
mkdir -p docs/img
for f in claims_forest strategy_classes first_generations; do
  cp "studies/paper/$f.png" "docs/img/study_$f.png"
done
mkdir -p docs/study
cp studies/paper/claims.csv studies/paper/run_claims.csv studies/paper/metrics.csv docs/study/
for f in fig3_history fig4_traces fig5_default fig6_single fig7_task3 fig8_basins fig9_choice; do
  cp "studies/paper/runs/default-1/analysis/$f.png" docs/img/
done
echo "study: studies/paper/study.html; tables: docs/study/; figures: docs/img/"
