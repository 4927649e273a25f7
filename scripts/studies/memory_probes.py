"""Where does a maze planner run's memory grow? Two candidates, each measured alone in this process.

    OMP_NUM_THREADS=1 python scripts/studies/memory_probes.py [--rows 8000] [--episodes 60]

* ``meta_buffer``: the planner's meta-transition FIFO (``planner.meta.MetaBuffer``) at the maze_cpu size
  (``buffer_size`` rows of the PPO observation): resident memory after it is built, and after ``--rows``
  rows are written. If its rows became resident only as they were first written, a run's memory would grow
  by a row's bytes a step until the FIFO is full.
* ``maze_env``: the maze_cpu env alone (a new maze every episode), ``--episodes`` episodes of random
  actions: resident memory every 10 episodes.

Prints one line per probe (MB of resident memory, from /proc/self/statm).
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def resident_mb() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * 4096 / 2**20


def meta_buffer(rows: int, capacity: int = 32768, obs_dim: int = 3334) -> dict[str, float]:
    from planner.meta import MetaBuffer

    before = resident_mb()
    buffer = MetaBuffer(capacity, obs_dim, 8, 1.0, 1.0)
    built = resident_mb()
    obs = torch.randn(obs_dim)
    for _ in range(rows):
        buffer.add(obs, 0, 0.0, False, False, 0.0, 0.0, False)
    written = resident_mb()
    return {
        "built_mb": built - before,
        "rows": rows,
        "written_mb": written - built,
        "kb_per_row": (written - built) * 1024 / max(1, rows),
        "row_kb": obs_dim * 4 / 1024,
    }


def maze_env(episodes: int) -> list[tuple[int, float]]:
    import dreamer
    import envs
    import tools

    config = tools.load_config(["maze", "maze_cpu"], ["--maze.porosity", "0.4"])
    env = envs.make_env(config.task, dreamer.env_config(config, dreamer.Schedule.from_config(config)), seed=0)
    rng = np.random.default_rng(0)
    eye = np.eye(env.action_space.shape[0], dtype=np.float32)
    curve = []
    for episode in range(episodes):
        env.reset(seed=episode)
        done = False
        while not done:
            _, _, terminated, truncated, _ = env.step(eye[rng.integers(len(eye))])
            done = terminated or truncated
        if episode % 10 == 0 or episode == episodes - 1:
            curve.append((episode + 1, round(resident_mb(), 1)))
    env.close()
    return curve


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, default=8000)
    parser.add_argument("--episodes", type=int, default=60)
    args = parser.parse_args(argv)
    out = meta_buffer(args.rows)
    print(
        f"meta_buffer: +{out['built_mb']:.0f} MB when built, +{out['written_mb']:.1f} MB after {out['rows']} rows "
        f"({out['kb_per_row']:.2f} KB a row; a row is {out['row_kb']:.1f} KB)"
    )
    curve = maze_env(args.episodes)
    print("maze_env: resident MB after episodes " + ", ".join(f"{e}: {m}" for e, m in curve))
    return 0


if __name__ == "__main__":
    sys.exit(main())
