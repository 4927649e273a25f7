#!/usr/bin/env bash
# Rebuild results/cpu from the logdirs (see results/cpu/README.md); paths below are under results/cpu:
#   scripts/cpu/collect.sh [RUNS_ROOT]        # default runs
# 1. sizing runs (RUNS_ROOT/sizing/<name>/): copies metrics.jsonl, config.yaml, done.json, time.txt and
#    machine.jsonl (the machine of each start) to sizing/<name>/, diagnoses the final weights
#    (sizing/<name>/diagnosis/) and prints sizing.py's table;
# 2. campaign runs (RUNS_ROOT/maze_porosity_cpu/<task>/<method>/<seed>/): copies the same to
#    runs/maze_porosity_cpu/..., draws the figures (figures/), writes the headline (headline.md, from
#    scripts/headline.py) and diagnoses every run whose logdir is here (diagnosis/, keeping the others).
# Logdirs, checkpoints and replay stay out of git; a diagnosis needs the logdir, so it is redone only
# where the logdir is here.
set -euo pipefail
ROOT=${1:-runs}
HERE=$(cd "$(dirname "$0")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)
RESULTS=$REPO/results/cpu
PY=${PYTHON:-$REPO/.venv/bin/python}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}

copy_run() {   # copy_run LOGDIR DEST
  mkdir -p "$2"
  cp "$1/metrics.jsonl" "$1/config.yaml" "$2/"
  for f in done.json time.txt machine.jsonl; do if [ -f "$1/$f" ]; then cp "$1/$f" "$2/"; fi; done
}

for run in "$ROOT"/sizing/*/; do
  [ -f "$run/done.json" ] || continue
  name=$(basename "$run")
  copy_run "$run" "$RESULTS/sizing/$name"
  if [ -f "$run/checkpoint.pt" ] && [ ! -f "$RESULTS/sizing/$name/diagnosis/diagnosis.json" ]; then
    "$PY" "$REPO/scripts/diagnose.py" "$run" --out "$RESULTS/sizing/$name/diagnosis"
  fi
done
"$PY" "$HERE/sizing.py" "$RESULTS/sizing"

shopt -s nullglob
campaign=("$ROOT"/maze_porosity_cpu/*/*/*/)
[ ${#campaign[@]} -gt 0 ] || exit 0
finished=()
for run in "${campaign[@]}"; do
  [ -f "$run/done.json" ] || continue
  rel=${run#"$ROOT"/}
  copy_run "$run" "$RESULTS/runs/$rel"
  case "$run" in */ppo/*) ;; *) finished+=("$run") ;; esac   # PPO has no world model to diagnose
done
METRICS="map_coverage visited_fraction boxes_found episode_return kl prior_entropy image_loss map_loss reward_loss
         meta_value_loss meta_explained_variance meta_entropy plan_replan_rate plan_length_mean
         plan_candidate_score_std plan_candidate_entropy_std plan_candidate_reward_std plan_chosen_mode_rank
         plan_latency_median fps"
FLAGS=()
for m in $METRICS; do FLAGS+=(--metric "$m"); done
# --common_steps: a time_budget may stop a plan run (~1.5x a dreamer step) before base Dreamer's run
"$PY" "$REPO/scripts/plot.py" "$RESULTS/runs" --out "$RESULTS/figures" --common_steps "${FLAGS[@]}"
"$PY" "$REPO/scripts/headline.py" "$RESULTS/runs" --common_steps > "$RESULTS/headline.md"
if [ ${#finished[@]} -gt 0 ]; then
  # --merge: the committed diagnoses of runs whose logdirs are not on this machine are kept
  "$PY" "$REPO/scripts/diagnose.py" "${finished[@]}" --out "$RESULTS/diagnosis" --merge
fi
