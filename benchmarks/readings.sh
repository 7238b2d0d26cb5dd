#!/usr/bin/env bash
# Regenerate everything behind docs/REPLICATION.md's score-readings sections, resuming what is there.
#   bash benchmarks/readings.sh            # landscape, screening, the re-judged reconstruction study
# 1. the landscape table (benchmarks/landscape.sh: 4 x 100,000 random genomes under all six readings);
# 2. the screening (studies/readings.toml: 8 seeds x 300 generations per cell; finished runs are kept in
#    docs/study/readings/runs and restored);
# 3. the full study of the cell its choice rule picks: `bar`, today's readings, whose 20 x 1500 runs are the
#    kept full reconstruction study's (docs/REPLICATION.md, "The score-readings screening: results"), judged
#    by the readings rules (studies/reconstruction-full-readings.toml; none is computed again).
# Each resumes when run again. Tables go to docs/study/readings*/ and are printed to studies/*/tables.md.
set -euo pipefail
cd "$(dirname "$0")/.."
bash benchmarks/landscape.sh
python benchmarks/landscape_table.py > docs/study/landscape/table.md
python benchmarks/keep_study.py studies/readings --restore   # runs finished in earlier sessions
coordinator study studies/readings.toml --quiet
python benchmarks/keep_study.py studies/readings
python benchmarks/reconstruction_tables.py studies/readings --copy docs/study/readings > studies/readings/tables.md
python benchmarks/keep_study.py studies/reconstruction-full-readings --restore --kept docs/study/reconstruction-full/runs
coordinator study studies/reconstruction-full-readings.toml --quiet
python benchmarks/reconstruction_tables.py studies/reconstruction-full-readings \
    --copy docs/study/reconstruction-full-readings > studies/reconstruction-full-readings/tables.md
echo "tables: docs/study/landscape/table.md, studies/readings*/tables.md, docs/study/readings*/"
