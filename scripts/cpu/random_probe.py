"""What a policy that learns nothing scores on a maze configuration: uniform random actions
(Dreamer's prefill, the default) or ``--policy forward``, a reflex that walks ahead and turns when
a wall stops it (no memory of the map: what motion habits alone reach).

    python scripts/cpu/random_probe.py --episodes 20 --rows 3 --cols 3 --limit 300 --forward 0.3 ...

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
    p.add_argument(
        "--policy",
        choices=("uniform", "forward"),
        default="uniform",
        help="uniform: Dreamer's prefill; forward: full steps ahead, a random turn of 1-3 "
        "steps when a wall stops it (a reflex with no memory of the map)",
    )
    return p


def make_env(a: argparse.Namespace) -> "maze.MazeExplorer":
    return maze.MazeExplorer(
        seed=a.seed,
        size=a.size,
        time_limit=a.limit,
        num_rows=a.rows,
        num_cols=a.cols,
        porosity=a.porosity,
        forward_step=a.forward,
        strafe_step=a.forward,
        turn_step=a.turn,
        proximity_range=a.range,
        baseline_reward=a.baseline,
        blur=a.blur,
    )


class ForwardReflex:
    """Walk ahead at full step; when the last step moved the agent less than half a step (a wall
    stopped it, or it slides along one), turn one way (chosen at random) for 1-3 steps. What
    coverage a policy without any memory of the map reaches."""

    def __init__(self, env, rng):
        self.env, self.rng = env, rng
        self.reset()

    def reset(self) -> None:
        """Forget the previous episode's turn and position (call after each ``env.reset``)."""
        self.turning, self.last = [], None

    def __call__(self) -> np.ndarray:
        pos = np.array(self.env.world.agent.pos)
        # self.last is set only by a forward step: a turn moves nothing and must not count as blocked
        if self.last is not None and np.linalg.norm(pos - self.last) < 0.5 * self.env.forward_step:
            self.turning = [self.rng.choice((-1.0, 1.0))] * int(self.rng.integers(1, 4))
        self.last = None
        if self.turning:
            return np.array([0.0, 0.0, self.turning.pop()])
        self.last = pos
        return np.array([1.0, 0.0, 0.0])


def main():
    a = parser().parse_args()
    env = make_env(a)
    rng = np.random.default_rng(a.seed)
    act = ForwardReflex(env, rng) if a.policy == "forward" else (lambda: rng.uniform(-1, 1, 3))
    rows, steps, seconds, explore_new = [], 0, 0.0, []
    for _ in range(a.episodes):
        env.reset()
        if a.policy == "forward":
            act.reset()
        sums = {"baseline": 0.0, "exploration": 0.0, "proximity": 0.0, "goal": 0.0}
        length, done = 0, False
        while not done:
            t = time.perf_counter()
            _, _, term, trunc, info = env.step(act())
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
