#!/usr/bin/env bash
# Kill -9 a run mid-way, resume it, and compare it with uninterrupted runs (issue 15, item 5).
#
# Runs RECIPE (dqn_crafter_cpu, on real Crafter, by default) for FRAMES frames: seeds 0, 1 and 2 uninterrupted, and
# seed 0 again, killed with SIGKILL once it has logged KILL frames (between two checkpoints),
# then resumed with the same command plus resume=. benchmarks/kill_resume.py checks the folders:
# no metrics row twice, the buffer holding exactly the checkpoint's frames, and the resumed
# run's final evaluation (the metrics.csv column METRIC) against the spread of the uninterrupted
# seeds. It writes benchmarks/results/NAME.json.
#
# Usage: benchmarks/kill_resume.sh [OUT_DIR]
#   FRAMES=20000 EVERY=5000 KILL=12500 EPISODES=8 PY=.venv/bin/python
#   RECIPE=dqn_crafter_cpu METRIC=eval/crafter_score NAME=kill_resume
#   EXTRA="key=value ..." (more overrides for every run)
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/kill_resume}
PY=${PY:-.venv/bin/python}
FRAMES=${FRAMES:-20000}
EVERY=${EVERY:-5000}
KILL=${KILL:-12500}
EPISODES=${EPISODES:-8}
RECIPE=${RECIPE:-dqn_crafter_cpu}
METRIC=${METRIC:-eval/crafter_score}
NAME=${NAME:-kill_resume}
read -r -a extra <<<"${EXTRA:-}"
common=("recipe=$RECIPE" "total_frames=$FRAMES" "eval_every=$EVERY"
  "checkpoint_every=$EVERY" "eval_episodes=$EPISODES" logger.progress=false
  logger.video=false threads=1 "${extra[@]}")
train() { "$PY" -m reverie.pipeline.cli train "${common[@]}" "$@"; }

mkdir -p "$OUT"
rm -rf "$OUT"/seed* "$OUT"/killed "$OUT"/at_kill.json
# the uninterrupted seeds, two at a time on a 2-core machine
train seed=0 "run_dir=$OUT/seed0" >"$OUT/seed0.log" 2>&1 &
train seed=1 "run_dir=$OUT/seed1" >"$OUT/seed1.log" 2>&1 &
wait
train seed=2 "run_dir=$OUT/seed2" >"$OUT/seed2.log" 2>&1 &

# seed 0 again, beside seed 2: killed once metrics.csv has a row at KILL frames or later;
# started without the function, so that $! is the training process itself, not a subshell
"$PY" -m reverie.pipeline.cli train "${common[@]}" seed=0 "run_dir=$OUT/killed" \
  >"$OUT/killed.log" 2>&1 &
pid=$!
until [ -f "$OUT/killed/metrics.csv" ] &&
  awk -F, -v k="$KILL" 'NR > 1 && $1 + 0 >= k { found = 1 } END { exit !found }' \
    "$OUT/killed/metrics.csv"; do
  kill -0 "$pid" 2>/dev/null || { echo "the run ended before $KILL frames" >&2; exit 1; }
  sleep 0.5
done
kill -9 "$pid"
wait "$pid" 2>/dev/null || true
# what the killed folder held: its checkpoint, buffer and rows, before the resume touches them
"$PY" benchmarks/kill_resume.py --at-kill "$OUT/killed"
train seed=0 "run_dir=$OUT/killed" "resume=$OUT/killed" >"$OUT/resumed.log" 2>&1
wait
"$PY" benchmarks/kill_resume.py --compare "$OUT" --frames "$FRAMES" --kill "$KILL" \
  --metric "$METRIC" --name "$NAME" --command "benchmarks/kill_resume.sh (RECIPE=$RECIPE \
FRAMES=$FRAMES EVERY=$EVERY KILL=$KILL EPISODES=$EPISODES EXTRA=${EXTRA:-})"
