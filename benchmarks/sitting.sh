#!/usr/bin/env bash
# Every figure of docs/PERFORMANCE.md's machine tables in one go (about 25 minutes on the AMD EPYC machine of
# 2026-12-17; the issue-26 lines at its end, 20 more on the Intel one of 2026-12-22),
# so that the whole-run and study figures share the machine state of the kernel figure.
#   bash benchmarks/sitting.sh [OUT_DIR]      (OUT_DIR: scratch space, default a temporary directory)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
case $PY in /*) ;; */*) PY="$PWD/$PY" ;; esac   # an absolute path: one line below runs in another tree
OUT=${1:-$(mktemp -d)}
# every run here is in the maze the figures are measured in (the built-in one, a new run's maze until issue 17)
MAZE=$("$PY" -c 'from common.model.maze import BUILTIN_MAZE; print(BUILTIN_MAZE)')
date -u
for i in 1 2 3 4 5; do "$PY" -m coordinator bench --cores 1 | grep "M agent" | tr '\n' ' '; echo; done
"$PY" -m coordinator bench --cores 2 | tail -2
"$PY" benchmarks/throughput.py --workers 2 --generations 40 --runs 4
rm -rf "$OUT/k40"
"$PY" -m coordinator run --generations 40 --maze "$MAZE" --out "$OUT/k40" --quiet
"$PY" -m coordinator bench --run "$OUT/k40/tmaze-1" | tail -1
"$PY" benchmarks/kernel_breakdown.py "$OUT/k40/tmaze-1"
"$PY" benchmarks/cpu_by_thread.py --workers 2 --generations 40
"$PY" benchmarks/generation_timeline.py --workers 2
"$PY" benchmarks/generation_timeline.py --workers 1
rm -rf "$OUT/paper"
/usr/bin/time -v "$PY" -m coordinator run --maze "$MAZE" --out "$OUT/paper" --quiet 2>&1 | grep -E "^run |Elapsed|Maximum resident"
"$PY" benchmarks/pool_overhead.py --workers 4 --items 3000
"$PY" benchmarks/pool_overhead.py --workers 4 --items 3000 --kind ga > "$OUT/pool_ga.txt"  # (| head: a broken pipe)
head -1 "$OUT/pool_ga.txt"
# the paper study's seed-1 run, kept under docs/ (the same history since 2026-12-15)
cmp "$OUT/paper/tmaze-1/history.csv" docs/study/paper/runs/default-1/history.csv && echo "history identical to the study's seed-1 run"
time "$PY" -m coordinator analyze "$OUT/paper/tmaze-1" --out "$OUT/analysis" | tail -1
"$PY" benchmarks/confirm_cost.py
"$PY" benchmarks/run_ab.py --rev f0b0cec --rounds 5   # before the workers a job starts were trusted
# shared prefixes (issue 26): the kernel and a run against the code before them, and the fingerprints
"$PY" benchmarks/kernel_ab.py --rev ecae85a~1 --unshared --run "$OUT/k40/tmaze-1" --rounds 3 | tail -5
"$PY" benchmarks/run_ab.py --rev ecae85a~1 --rounds 3 --generations 30 --maze stem3-climb60-bar
"$PY" benchmarks/fingerprint_ab.py --runs 10 --rounds 3 --rev 803c8bc --rev ecae85a~1   # 803c8bc: before kids
# one worker's profile in the pool, the code before shared prefixes and today's (py-spy: pip install py-spy)
if command -v py-spy >/dev/null; then
  git worktree add -f "$OUT/old" ecae85a~1 >/dev/null 2>&1 || true
  bash benchmarks/worker_profile.sh "$OUT/old" | tail -4 | head -3
  bash benchmarks/worker_profile.sh | tail -4 | head -3
  git worktree remove --force "$OUT/old" || true
fi
"$PY" benchmarks/hoarders.py | tail -1
"$PY" benchmarks/hoarders.py --rotating | tail -1
"$PY" benchmarks/checks_cost.py --population 1000 --generations 20 --repeats 2 | tail -9
"$PY" benchmarks/zenoh_latency.py | tail -2
if [ "$(id -u)" = 0 ]; then "$PY" benchmarks/latency.py 2>/dev/null | tail -7; fi   # network namespaces: root
# a run in the default maze, as `coordinator run` alone makes it: the full reconstruction study's seed 1
rm -rf "$OUT/default"
/usr/bin/time -v "$PY" -m coordinator run --out "$OUT/default" --quiet 2>&1 | grep -E "^run |Elapsed|Maximum resident"
cmp "$OUT/default/tmaze-1/history.csv" docs/study/reconstruction-full/runs/s3c60-bar-1/history.csv \
  && echo "history identical to the reconstruction study's seed-1 run"
# issue 26 on the paper scale: the same run in the code before shared prefixes (generations 2-1500 of
# each), the kernel on its last population, and a 3-seed study of the default cell
git worktree add -f "$OUT/old26" ecae85a~1 >/dev/null 2>&1 || true
rm -rf "$OUT/default-old"
(cd "$OUT/old26" && PYTHONPATH="$OUT/old26" "$PY" -m coordinator run --maze stem3-climb60-bar --out "$OUT/default-old" --quiet)
git worktree remove --force "$OUT/old26" || true
for d in default default-old; do
  "$PY" -c "import sys; sys.path.insert(0, 'benchmarks'); from run_rate import steady; s = steady('$OUT/$d/tmaze-1'); \
print('$d: generations 2-1500 in', round(s['wall_s'], 1), 's,', round(s['steps_per_s'] / 1e6, 2), 'M/s')"
done
"$PY" benchmarks/kernel_ab.py --rev ecae85a~1 --unshared --run "$OUT/default/tmaze-1" --rounds 3 | tail -5
sed -e 's/^seeds = .*/seeds = "1-3"/' -e "s#^maze = \"#maze = \"$PWD/#" studies/reconstruction-full.toml > "$OUT/study3.toml"
rm -rf "$OUT/study3"
"$PY" -m coordinator study "$OUT/study3.toml" --out "$OUT/study3" --quiet | tail -1
"$PY" benchmarks/generation_timeline.py --workers 2 --generations 30 --maze stem3-climb60-bar
"$PY" benchmarks/cpu_by_thread.py --workers 2 --generations 60 | grep -E "^60 gen|python|ended|all"
date -u
