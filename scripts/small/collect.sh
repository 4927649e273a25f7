#!/usr/bin/env bash
# Rebuild results/small from the experiment runner's logdirs (see results/small/README.md); paths below
# are under results/small:
#   scripts/small/collect.sh [RUNS_ROOT]        # default runs
# 1. copies each run's metrics.jsonl, config.yaml and done.json to runs/<experiment>/<task>/<method>/<seed>/
#    (small; logdirs, checkpoints and replay stay out of git) and writes run_times.csv from done.json;
# 2. draws the figures and CSVs from the copies (figures/), so that anyone can redraw them;
# 3. diagnoses the porosity-0.4 runs from their checkpoints and replay (diagnosis/; needs the logdirs),
#    renders plan/0's videos and frames (videos/) and writes the headline table (headline.md).
set -euo pipefail
ROOT=${1:-runs}
HERE=$(cd "$(dirname "$0")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)
RESULTS=$REPO/results/small
PY=${PYTHON:-$REPO/.venv/bin/python}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}

for run in "$ROOT"/maze_porosity_small/*/*/*/; do
  [ -f "$run/metrics.jsonl" ] || continue
  rel=${run#"$ROOT"/}
  mkdir -p "$RESULTS/runs/$rel"
  cp "$run/metrics.jsonl" "$run/config.yaml" "$RESULTS/runs/$rel/"
  if [ -f "$run/done.json" ]; then cp "$run/done.json" "$RESULTS/runs/$rel/"; fi
done

"$PY" - "$RESULTS/runs" > "$RESULTS/run_times.csv" <<'EOF'
import json, pathlib, sys
root = pathlib.Path(sys.argv[1])
print("run,finished,frames,training_seconds")
for done in sorted(root.glob("*/*/*/*/metrics.jsonl")):
    marker = done.with_name("done.json")
    info = json.loads(marker.read_text()) if marker.exists() else {}
    rel = done.parent.relative_to(root)
    print(f"{rel},{bool(info)},{info.get('frames', '')},{info.get('elapsed_s', 0):.0f}")
EOF

METRICS="map_coverage visited_fraction boxes_found episode_return kl prior_entropy image_loss map_loss
         meta_value_loss meta_explained_variance meta_entropy plan_replan_rate plan_length_mean
         plan_candidate_score_std plan_candidate_entropy_std plan_candidate_reward_std plan_chosen_mode_rank
         plan_latency_median fps"
FLAGS=()
for m in $METRICS; do FLAGS+=(--metric "$m"); done
"$PY" "$REPO/scripts/plot.py" "$RESULTS/runs" --out "$RESULTS/figures" "${FLAGS[@]}"

"$PY" "$REPO/scripts/diagnose.py" "$ROOT"/maze_porosity_small/maze_p0.4/{dreamer,plan}/* --out "$RESULTS/diagnosis"

"$PY" "$REPO/scripts/render_videos.py" "$ROOT"/maze_porosity_small/maze_p0.4/plan/0 --out "$RESULTS/videos"
"$PY" "$HERE/headline.py" "$RESULTS/runs" > "$RESULTS/headline.md"
"$PY" - "$RESULTS/videos" <<'PYEOF'
import pathlib, sys
from PIL import Image
for gif in sorted(pathlib.Path(sys.argv[1]).glob("*.gif")):   # one still per GIF, 3x, for a report
    image = Image.open(gif)
    image.seek(min(image.n_frames - 1, 20))
    still = image.convert("RGB")
    still.resize((still.width * 3, still.height * 3), Image.NEAREST).save(gif.with_name(gif.stem + "_frame.png"))
PYEOF
