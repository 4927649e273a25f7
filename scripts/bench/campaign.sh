#!/bin/bash
# The before/after campaign of results/bench/performance.md, as it ran (2026-12-15 03:19-03:41 UTC), from the repository root:
#   $BASE       a worktree of the code before (git worktree add $BASE 145317f), its own .venv linked
#   $MAIN       the code after (d7ab1c4; default: the current directory)
#   /tmp/ref    a copy of scripts/reference/*.py beside an unmodified dreamerv3-torch copy (see bench_ref.py; it then
#               looked in ./dreamerv3-torch beside itself, now it takes $DREAMERV3_TORCH, exported for a rerun)
# Nothing else ran on the 2-core box meanwhile. Outputs: results/bench/campaign/*.txt (and *.json from main).
C=${C:-$PWD/results/bench/campaign}
MAIN=${MAIN:-$PWD}
BASE=${BASE:?set BASE to a worktree of the code before}
REFSZ="--encoder.cnn_depth 32 --decoder.cnn_depth 32 --dyn_rec_depth 1"
upd() { # tree tag threads args...
  local tree=$1 tag=$2 th=$3; shift 3
  local out=""; [ $tree = main ] && out="--out $C/$tag.json"
  (cd "$([ $tree = base ] && echo "$BASE" || echo "$MAIN")" && OMP_NUM_THREADS=$th .venv/bin/python scripts/bench_update.py "$@" $out 2>&1 | grep -v -i warn > $C/$tag.txt)
}
date > $C/start
for r in 1 2; do
  (cd /tmp/ref && OMP_NUM_THREADS=2 "$MAIN"/.venv/bin/python bench_ref.py --threads 2 --iters 3 --warmup 1 > $C/A_ref_r$r.txt 2>&1)
  upd base A_base_r$r 2 --configs dmc_vision $REFSZ --iters 3 --warmup 1
  upd main A_main_r$r 2 --configs dmc_vision $REFSZ --iters 3 --warmup 1
  upd main A_main16_r$r 2 --configs dmc_vision $REFSZ --iters 3 --warmup 1 --cpu_precision 16
done
upd base B_base 2 --configs dmc_vision --iters 3 --warmup 1
upd main B_main 2 --configs dmc_vision --iters 3 --warmup 1
upd main B_main16 2 --configs dmc_vision --iters 3 --warmup 1 --cpu_precision 16
for sz in ref default; do
  extra=""; [ $sz = ref ] && extra="$REFSZ"; refx=""; [ $sz = ref ] && refx="--dyn_rec_depth 1" || refx="--dyn_rec_depth 2 --cnn_depth 64"
  (cd /tmp/ref && "$MAIN"/.venv/bin/python bench_ref_plan.py --threads 2 $refx > $C/P_${sz}_ref.txt 2>&1)
  (cd "$BASE" && .venv/bin/python scripts/bench_planner.py --quick --no-ppo --threads 2 --configs dmc_vision $extra --out $C/P_${sz}_base.json > $C/P_${sz}_base.txt 2>&1)
  (cd "$MAIN" && .venv/bin/python scripts/bench_planner.py --quick --no-ppo --threads 2 --configs dmc_vision $extra --out $C/P_${sz}_main.json > $C/P_${sz}_main.txt 2>&1)
done
for r in 1 2; do
  for t in base main main16; do
    tree=${t%16}; x=""; [ $t = main16 ] && x="--cpu_precision 16"
    upd $tree D_cpu_bench_${t}_r$r 1 --configs dmc_vision cpu_bench --iters 5 --warmup 1 $x
    upd $tree D_maze_small_${t}_r$r 1 --configs maze maze_small --iters 5 --warmup 1 $x
    upd $tree D_maze_tiny_${t}_r$r 1 --configs maze tiny --batch_size 16 --batch_length 64 --iters 5 --warmup 1 $x
  done
done
date > $C/end
