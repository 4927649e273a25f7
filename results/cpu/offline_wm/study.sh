#!/usr/bin/env bash
# The offline world-model study of results/cpu/sizing.md: a fresh maze_cpu world model trained alone
# on a finished run's replay (scripts/offline_wm.py), one lever per row, two rows at a time, one
# thread each. Writes NAME.jsonl (one object per evaluation) and NAME.md (the table) beside this file.
#
#   bash results/cpu/offline_wm/study.sh REPLAY UPDATES NAME "LEVER..." [NAME "LEVER..." ...]
#   bash results/cpu/offline_wm/study.sh /work/runs/sizing/s6_score_at_draw/train_eps 1500 \
#       base "" z32 "--dyn_discrete 32" cnn48 "--encoder.cnn_depth 48 --decoder.cnn_depth 48"
#
# EVAL_UPDATES (default 500) sets the updates between evaluations; HOLDOUT (default 10) the newest
# episodes kept out of training. The replay is only read.
set -euo pipefail
if [ $# -lt 4 ] || [ $(( ($# - 2) % 2 )) -ne 0 ]; then
    echo "usage: $0 REPLAY UPDATES NAME \"LEVER...\" [NAME \"LEVER...\" ...]" >&2
    exit 2
fi
here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/../../.." && pwd)
replay=$1 updates=$2
shift 2
[ -d "$replay" ] || { echo "error: no replay directory $replay (a run's train_eps)" >&2; exit 2; }
cd "$repo"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
pids=()
while [ $# -gt 0 ]; do
    name=$1 lever=$2
    shift 2
    # shellcheck disable=SC2086  # the lever is a list of flags
    ( python scripts/offline_wm.py --replay "$replay" --out "$here/$name.jsonl" --updates "$updates" \
          --eval-updates "${EVAL_UPDATES:-500}" --holdout "${HOLDOUT:-10}" --configs maze maze_cpu no_plan $lever \
          > "$here/$name.log" 2>&1
      grep '^|' "$here/$name.log" > "$here/$name.md"
      rm "$here/$name.log" ) &
    pids+=($!)
    if [ ${#pids[@]} -ge 2 ]; then wait "${pids[0]}"; pids=("${pids[@]:1}"); fi
done
wait
