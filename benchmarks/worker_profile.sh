#!/usr/bin/env bash
# One worker's profile in a real pool: a 1000-genome run of 25 generations (seed 1) with one
# external worker under py-spy (pip install py-spy), then where its time went and the kernel
# in process on the run's last population (coordinator bench --run).
#   bash benchmarks/worker_profile.sh [TREE]      # TREE: another checkout (e.g. a worktree of an older commit)
set -euo pipefail
TREE="$(cd "${1:-$(dirname "$0")/..}" && pwd)"
HERE="$(cd "$(dirname "$0")" && pwd)"
OUT="$(mktemp -d)"
cd "$TREE"
export PYTHONPATH="$TREE"
python -c "from common.model.warmup import warm_kernel; warm_kernel()"   # compile before timing
PORT=$(python -c "from common.wire.zconfig import free_port; print(free_port())")
python -m coordinator run --name prof --seed 1 --population 1000 --generations 25 --workers 0 \
  --listen "tcp/127.0.0.1:$PORT" --out "$OUT" --quiet --jsonl > "$OUT/run.jsonl" &
RUN=$!
py-spy record -r 200 -f raw -o "$OUT/worker.txt" -- python -m worker --connect "tcp/127.0.0.1:$PORT" --jobs 1 \
  > "$OUT/py-spy.log" 2>&1 &
SPY=$!
wait $RUN
pkill -INT -f "worker --connect tcp/127.0.0.1:$PORT" || true
wait $SPY || true
tail -1 "$OUT/run.jsonl" | python -c "import json,sys; s=json.load(sys.stdin)['summary']; print(f\"run: {s['wall_s']} s, {s['agent_steps']:,} agent-steps\")"
python "$HERE/profile_split.py" "$OUT/worker.txt"
python -m coordinator bench --run "$OUT/prof-1" --json
echo "files: $OUT"
