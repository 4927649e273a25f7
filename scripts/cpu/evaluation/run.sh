#!/usr/bin/env bash
# The policies of each run's final weights on the same EPISODES (default 20) mazes (evaluate.py's default env seeds:
# the run's seed + 10**6 + i), then the table (results/cpu/evaluation/README.md):
#   OMP_NUM_THREADS=1 bash scripts/cpu/evaluation/run.sh RUN_DIR [RUN_DIR ...]
# RUN_DIR: a campaign logdir (.../maze_porosity_cpu/maze_p0.4/<method>/<seed>, with its checkpoint).
# Per run: the sampled actor, the greedy actor, the planner replanning every step (no meta-head) and,
# for a run trained with the planner, the planner with its own meta-head. Writes <method><seed>_<policy>.json to results/cpu/evaluation/.
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
REPO=$(cd "$HERE/../../.." && pwd)
RESULTS=$REPO/results/cpu/evaluation
PY=${PYTHON:-$REPO/.venv/bin/python}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
for run in "$@"; do
  name=$(basename "$(dirname "$run")")$(basename "$run")
  for policy in sample greedy mpc plan; do
    flag=--$policy; [ "$policy" = greedy ] && flag=""
    if [ "$policy" = plan ] && grep -q "^use_plan: false" "$run/config.yaml"; then continue; fi
    "$PY" "$REPO/scripts/evaluate.py" --logdir "$run" --episodes "${EPISODES:-20}" $flag --out "$RESULTS/${name}_$policy.json"
  done
done
"$PY" "$HERE/table.py" "$RESULTS"/*.json | tee "$RESULTS/table.md"
