#!/usr/bin/env bash
# The landscape table of docs/REPLICATION.md ("The landscape before evolution"): 100,000 random
# genomes under every reading of the score, in both 3-wide mazes, at initial weights 0.3 and 1.0.
#   bash benchmarks/landscape.sh [GENOMES]      # writes docs/study/landscape/*.json (skips those present)
#   python benchmarks/landscape_table.py        # prints the table from them
set -euo pipefail
cd "$(dirname "$0")/.."
n="${1:-100000}"
out=docs/study/landscape
mkdir -p "$out"
for maze in stem3-climb60-bar stem3-climb60-side; do
  for w in 0.3 1.0; do
    f="$out/$maze-w$w.json"
    [ -s "$f" ] && continue
    coordinator landscape --maze "$maze" --init-weight "$w" --genomes "$n" --all-readings --json --quiet > "$f.tmp"
    mv "$f.tmp" "$f"
  done
done
