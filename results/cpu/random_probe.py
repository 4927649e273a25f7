"""What a uniform random policy (Dreamer's prefill) scores on a maze configuration.

    python results/cpu/random_probe.py --episodes 20 --rows 3 --cols 3 --limit 300 --forward 0.3 ...

Prints, per configuration: mean +- std over episodes of map coverage, maze cells visited, boxes,
episode length, each reward term's episode sum, the mean per-step exploration reward on steps that
mark new map cells, and env steps per second. The coverage here is the "random" row the learning
bar of results/cpu/sizing.md compares against.
"""
import argparse
import json
import os
import sys
import time

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
from envs import maze  # noqa: E402


def parser() -> argparse.ArgumentParser:
    """The maze settings a probe runs on (shared with tour_probe.py)."""
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--rows", type=int, default=3)
    p.add_argument("--cols", type=int, default=3)
    p.add_argument("--size", type=int, default=32)
    p.add_argument("--limit", type=int, default=300)
    p.add_argument("--forward", type=float, default=0.15)
    p.add_argument("--turn", type=float, default=15.0)
    p.add_argument("--range", type=float, default=10.0)
    p.add_argument("--baseline", type=float, default=-10.0)
    p.add_argument("--blur", type=int, default=3)
    p.add_argument("--porosity", type=float, default=0.4)
    p.add_argument("--seed", type=int, default=0)
    return p


def make_env(a: argparse.Namespace) -> "maze.MazeExplorer":
    return maze.MazeExplorer(seed=a.seed, size=a.size, time_limit=a.limit, num_rows=a.rows, num_cols=a.cols,
                            porosity=a.porosity, forward_step=a.forward, strafe_step=a.forward,
                            turn_step=a.turn, proximity_range=a.range, baseline_reward=a.baseline, blur=a.blur)


def main():
    a = parser().parse_args()
    env = make_env(a)
    rng = np.random.default_rng(a.seed)
    rows, steps, seconds, explore_new = [], 0, 0.0, []
    for _ in range(a.episodes):
        env.reset()
        sums = {"baseline": 0.0, "exploration": 0.0, "proximity": 0.0, "goal": 0.0}
        length, done = 0, False
        while not done:
            t = time.perf_counter()
            _, _, term, trunc, info = env.step(rng.uniform(-1, 1, 3))
            seconds += time.perf_counter() - t
            steps += 1
            length += 1
            for k, v in info["reward_terms"].items():
                sums[k] += v
            if info["reward_terms"]["exploration"] > 0:
                explore_new.append(info["reward_terms"]["exploration"])
            done = term or trunc
        log = info["episode_log"]
        rows.append({"length": length, **log, **sums})
    keys = rows[0].keys()
    out = {k: (float(np.mean([r[k] for r in rows])), float(np.std([r[k] for r in rows]))) for k in keys}
    out["exploration_per_new_step"] = float(np.mean(explore_new)) if explore_new else 0.0
    out["new_step_fraction"] = len(explore_new) / steps
    out["env_steps_per_s"] = steps / seconds
    print(json.dumps({"args": vars(a), **out}))


if __name__ == "__main__":
    main()
