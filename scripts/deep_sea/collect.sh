#!/usr/bin/env bash
# Collect a Deep Sea campaign into results/deep_sea/: each run's small files (metrics.jsonl, config.yaml,
# done.json, bsuite's CSV) under results/deep_sea/runs/<task>/<method>/<seed>/, then the study
# (scripts/studies/deep_sea.py: bsuite's numbers, the world model's next-cell accuracy, the entropy and
# steering probes, heat maps) over every finished run.
#
#   bash scripts/deep_sea/collect.sh [ROOT]     # ROOT: the runner's --root (default runs)
#
# The probes read each run's checkpoint and replay, which stay out of git: a run collected on another
# machine keeps its files here, and the study covers the runs ROOT holds.
set -euo pipefail
cd "$(dirname "$0")/../.."
root="${1:-runs}"
out=results/deep_sea
finished=()
for done in "$root"/deep_sea/*/*/*/done.json; do
  [ -f "$done" ] || continue
  run="$(dirname "$done")"
  rel="${run#"$root"/deep_sea/}"
  mkdir -p "$out/runs/$rel"
  cp "$run/metrics.jsonl" "$run/config.yaml" "$run/done.json" "$out/runs/$rel/"
  [ -d "$run/bsuite" ] && cp "$run"/bsuite/*.csv "$out/runs/$rel/"
  finished+=("$run")
done
[ ${#finished[@]} -gt 0 ] || { echo "no finished deep_sea run under $root/deep_sea" >&2; exit 1; }
OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" .venv/bin/python scripts/studies/deep_sea.py "${finished[@]}" --out "$out"
