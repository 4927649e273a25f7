#!/usr/bin/env bash
# The GPU check of issue 11 (goal 5) as one prepared script: it runs everything, keeps going past
# a failed step, and writes one JSON.
#
#     bash scripts/bench_gpu.sh [OUT.json]          # default bench_gpu.json; PYTHON=... to choose python
#
# Steps (each under `timeout`, so one hang cannot stop the steps after it; about 6-9 minutes on one GPU):
#   update_eager, update_compiled    dmc_vision update, bf16 autocast (precision 16), eager / torch.compile
#                                    (the compiled step's warm-up seconds include compiling)
#   update_reference_sizes           the same, eager, at dreamerv3-torch's sizes (cnn_depth 32, rec depth 1)
#   planner_graph, planner_eager     the planning-call matrix H x N, CUDA graph / eager, fp32
#   planner_graph_bf16               the H=16, N=256 corner with plan_precision 16, and its agreement
#                                    with fp32 on the same trajectories
# Goals (issue 11): planning call H=16, N=256 <= 2 ms on an H100; update >= 3x faster than
# dreamerv3-torch on the same GPU (time it there with its own code, side by side).
set -u
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
OUT=${1:-bench_gpu.json}
TMP=$(mktemp -d)
REF=(--encoder.cnn_depth 32 --decoder.cnn_depth 32 --dyn_rec_depth 1)
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$TMP/gpu.csv" 2>&1 || true

run() {   # name, seconds, command...
    local name=$1 limit=$2; shift 2
    echo "== $name: $*" >&2
    local begin=$SECONDS
    timeout "$limit" "$@" > "$TMP/$name.log" 2>&1
    echo $? > "$TMP/$name.rc"
    echo $((SECONDS - begin)) > "$TMP/$name.wall"
    tail -n 3 "$TMP/$name.log" >&2
}

run update_eager 240 "$PY" scripts/bench_update.py --configs dmc_vision --device cuda --compile False \
    --precision 16 --iters 10 --warmup 3 --out "$TMP/update_eager.json"
run update_compiled 420 "$PY" scripts/bench_update.py --configs dmc_vision --device cuda --compile True \
    --precision 16 --iters 10 --warmup 3 --out "$TMP/update_compiled.json"
run update_reference_sizes 240 "$PY" scripts/bench_update.py --configs dmc_vision "${REF[@]}" --device cuda \
    --compile False --precision 16 --iters 10 --warmup 3 --out "$TMP/update_reference_sizes.json"
run planner_graph 300 "$PY" scripts/bench_planner.py --device cuda --no-ppo --precision-calls 0 \
    --out "$TMP/planner_graph.json"
run planner_eager 300 "$PY" scripts/bench_planner.py --device cuda --no-ppo --precision-calls 0 \
    --plan_cuda_graph False --out "$TMP/planner_eager.json"
run planner_graph_bf16 240 "$PY" scripts/bench_planner.py --device cuda --quick --no-ppo --precision-calls 20 \
    --plan_precision 16 --out "$TMP/planner_graph_bf16.json"

"$PY" - "$TMP" "$OUT" <<'EOF'
import json, pathlib, sys
tmp, out = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
result = {"gpu": (tmp / "gpu.csv").read_text().strip().splitlines()[-1:], "steps": {}}
for rc in sorted(tmp.glob("*.rc")):
    name = rc.stem
    step = {"returncode": int(rc.read_text()), "wall_s": int((tmp / f"{name}.wall").read_text()),
            "log_tail": (tmp / f"{name}.log").read_text()[-2000:]}
    if (tmp / f"{name}.json").exists():
        step["result"] = json.loads((tmp / f"{name}.json").read_text())
    result["steps"][name] = step
out.write_text(json.dumps(result, indent=1))
corner = lambda s: next((c for c in s.get("result", {}).get("latency", []) if (c["H"], c["N"]) == (16, 256)), None)
for name, step in result["steps"].items():
    r = step.get("result", {})
    figure = (f"{r['median_s']:.3f} s/update" if "median_s" in r else
              f"H=16 N=256 {corner(step)['median_s'] * 1e3:.2f} ms" if corner(step) else "no result")
    print(f"{name:24s} rc {step['returncode']:3d}  {step['wall_s']:4d} s  {figure}")
print(f"wrote {out}")
EOF
