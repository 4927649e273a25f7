"""What the reference's DMC step costs with and without its 64x64 render (results/parity/README.md).

The reference's ``envs/dmc.py`` renders an image every step; on its proprio settings no network
reads it, and ``run_ref.py`` skips that render (``skip_unread_renders``). This prints, per task,
the milliseconds per ``step`` of the reference's own ``DeepMindControl`` (action repeat 2) rendered
and unrendered, one thread, EGL. Run it outside the repository root (the repository's ``envs``
package would shadow the reference's):

  cd /tmp && MUJOCO_GL=egl OMP_NUM_THREADS=1 python /path/to/repo/scripts/reference/bench_ref_render.py \\
      [--tasks walker_stand reacher_easy] [--steps 300]
"""

import argparse
import os
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import run_ref  # noqa: E402


def ms_per_step(dmc, task: str, steps: int) -> float:
    env = dmc.DeepMindControl(task, 2, (64, 64), seed=0)
    env.reset()
    action = np.zeros(env.action_space.shape, np.float32)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(action)
    return (time.perf_counter() - start) / steps * 1e3


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--tasks", nargs="+", default=["walker_stand", "reacher_easy"])
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    ref = run_ref.reference_dir()
    if ref is None:
        print(f"error: dreamerv3-torch not found: {run_ref.MISSING}", file=sys.stderr)
        return 2
    os.environ.setdefault("MUJOCO_GL", "egl")
    run_ref.install_shims()
    sys.path.insert(0, str(ref))
    import envs.dmc as dmc

    rendered = {task: ms_per_step(dmc, task, args.steps) for task in args.tasks}
    run_ref.skip_unread_renders(dmc)
    for task in args.tasks:
        print(
            f"{task}: {rendered[task]:.2f} ms a step rendered, {ms_per_step(dmc, task, args.steps):.2f} ms unrendered"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
