#!/usr/bin/env bash
# Regenerate everything behind docs/REPLICATION.md's reconstruction sections, resuming what is there.
#   bash benchmarks/reconstruct.sh          # both studies
#   bash benchmarks/reconstruct.sh full     # the full study only (the screening's tables are committed)
# 1. the screening (studies/reconstruction.toml: 11 cells x 8 seeds x 300 generations), about
#    45 minutes on the 2-core test machine;
# 2. the full study of the cell its choice rule picks (studies/reconstruction-full.toml: 20 seeds x
#    1500 generations), about 3 hours (finished runs are kept in docs/study/reconstruction-full/runs
#    and restored, so it resumes on a fresh checkout too);
# each resumes when run again. Tables go to docs/study/reconstruction*/, figures to docs/img/.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${1:-}" != full ]; then
  coordinator study studies/reconstruction.toml --quiet
  python benchmarks/reconstruction_tables.py studies/reconstruction --img docs/img/reconstruction \
    --copy docs/study/reconstruction > studies/reconstruction/tables.md
fi
if [ -f studies/reconstruction-full.toml ]; then
  # runs finished in earlier sittings are kept in the repository (benchmarks/keep_study.py)
  python benchmarks/keep_study.py studies/reconstruction-full --restore
  coordinator study studies/reconstruction-full.toml --quiet
  python benchmarks/keep_study.py studies/reconstruction-full
  python benchmarks/reconstruction_tables.py studies/reconstruction-full --img docs/img/reconstruction-full \
    --copy docs/study/reconstruction-full > studies/reconstruction-full/tables.md
fi
echo "tables: studies/reconstruction*/tables.md, docs/study/reconstruction*/; figures: docs/img/reconstruction*/"
