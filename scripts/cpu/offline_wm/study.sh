#!/usr/bin/env bash
# The offline world-model study of results/cpu/sizing.md: a fresh maze_cpu world model trained alone
# on a finished run's replay (scripts/offline_wm.py), one lever per row, two rows at a time, one
# thread each. Writes NAME.jsonl (one object per evaluation) and NAME.md (the table) in
# results/cpu/offline_wm/.
#
#   bash scripts/cpu/offline_wm/study.sh REPLAY UPDATES NAME "LEVER..." [NAME "LEVER..." ...]
#   bash scripts/cpu/offline_wm/study.sh runs/sizing/s6_score_at_draw/train_eps 1500 \
#       base "" z32 "--dyn_discrete 32" cnn48 "--encoder.cnn_depth 48 --decoder.cnn_depth 48"
#
# A LEVER is flags separated by spaces, taken literally (no quoting, no globbing inside it).
# EVAL_UPDATES (default 500) sets the updates between evaluations; HOLDOUT (default 10) the newest
# episodes kept out of training. The replay is only read. A row that fails keeps its NAME.log
# (and no NAME.md); the script then exits 1 naming it, after the other rows have finished.
set -euo pipefail
if [ $# -lt 4 ] || [ $(( ($# - 2) % 2 )) -ne 0 ]; then
    echo "usage: $0 REPLAY UPDATES NAME \"LEVER...\" [NAME \"LEVER...\" ...]" >&2
    exit 2
fi
[ -d "$1" ] || { echo "error: no replay directory $1 (a run's train_eps)" >&2; exit 2; }
replay=$(cd "$1" && pwd)
updates=$2
shift 2
here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/../../.." && pwd)
out=$repo/results/cpu/offline_wm
mkdir -p "$out"
cd "$repo"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
set -f      # a lever's values (image|map, .*) are flags, not file patterns

row() {     # NAME LEVER: train one world model, then its table
    local name=$1 lever=$2
    rm -f "$out/$name.md"
    # shellcheck disable=SC2086  # the lever is a list of flags
    if python scripts/offline_wm.py --replay "$replay" --out "$out/$name.jsonl" --updates "$updates" \
           --eval-updates "${EVAL_UPDATES:-500}" --holdout "${HOLDOUT:-10}" --configs maze maze_cpu no_plan $lever \
           > "$out/$name.log" 2>&1; then
        grep '^|' "$out/$name.log" > "$out/$name.md"
        rm "$out/$name.log"
    else
        return 1
    fi
}

failed=()
while [ $# -gt 0 ]; do
    names=() pids=()
    for _ in 1 2; do            # two rows at a time, one per core
        [ $# -gt 0 ] || break
        row "$1" "$2" &
        names+=("$1") pids+=($!)
        shift 2
    done
    for i in "${!pids[@]}"; do
        wait "${pids[$i]}" || failed+=("${names[$i]}")
    done
done
if [ ${#failed[@]} -gt 0 ]; then
    echo "error: rows failed: ${failed[*]} (see results/cpu/offline_wm/NAME.log)" >&2
    exit 1
fi
