"""Environment steps per second: stock ``MiniWorld-Maze-v0`` against ``MazeExplorer`` (map on/off).

    python scripts/bench_maze.py [--steps 2000] [--repeats 3] [--size 64]

Each measurement runs in a fresh subprocess (one GL context per process, no interference), builds
the env once, resets it, warms up for 50 steps and then times ``--steps`` calls of ``step`` with
random actions (resets on episode end are not timed). Configurations are interleaved over
``--repeats`` rounds; the median per configuration is printed. Prints figures, asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = ("raw", "map", "nomap")


def measure(config: str, steps: int, size: int) -> float:
    """Steps per second of one configuration in this process."""
    import numpy as np

    rng = np.random.default_rng(0)
    if config == "raw":
        import pyglet

        pyglet.options["headless"] = True
        import gymnasium as gym
        import miniworld  # noqa: F401

        env = gym.make("MiniWorld-Maze-v0", obs_width=size, obs_height=size, window_width=size, window_height=size)

        def action():
            return int(rng.integers(3))  # turn left, turn right, forward (the env's action space)

    else:
        sys.path.insert(0, ROOT)
        from envs.maze import MazeExplorer

        env = MazeExplorer(size=size, use_map=config == "map", seed=0)

        def action():
            return rng.uniform(-1.0, 1.0, 3).astype(np.float32)

    env.reset(seed=0)
    for _ in range(50):
        env.step(action())
    elapsed, done_steps = 0.0, 0
    while done_steps < steps:
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action())
        elapsed += time.perf_counter() - start
        done_steps += 1
        if terminated or truncated:
            env.reset()
    return done_steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--child", choices=CONFIGS, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps({"steps_per_s": measure(args.child, args.steps, args.size)}))
        return
    results: dict[str, list[float]] = {c: [] for c in CONFIGS}
    for _ in range(args.repeats):
        for config in CONFIGS:
            out = subprocess.run(
                [sys.executable, __file__, "--child", config, "--steps", str(args.steps), "--size", str(args.size)],
                check=True,
                capture_output=True,
                text=True,
            )
            results[config].append(json.loads(out.stdout.strip().splitlines()[-1])["steps_per_s"])
    names = {
        "raw": "MiniWorld-Maze-v0 (stock)",
        "map": "MazeExplorer, with map",
        "nomap": "MazeExplorer, without map",
    }
    raw = statistics.median(results["raw"])
    print(
        f"obs {args.size}x{args.size}, {args.steps} timed steps, median of {args.repeats} runs, cpus={os.cpu_count()}"
    )
    for config in CONFIGS:
        med = statistics.median(results[config])
        runs = ", ".join(f"{v:.0f}" for v in results[config])
        print(f"{names[config]:28s} {med:7.1f} steps/s  ({med / raw:5.2f}x stock)  runs: {runs}")


if __name__ == "__main__":
    main()
