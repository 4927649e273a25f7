"""What a scripted tour scores on a maze configuration: the ceiling beside random_probe.py's floor.

    python scripts/cpu/tour_probe.py --episodes 20 --rows 3 --cols 3 --limit 300 --forward 0.3 --turn 30

The agent knows the maze (it reads the layout, no learning): it walks a depth-first tour of the
cells from its start cell, through cell centres, turning towards the next centre and stepping
forward when it faces it. Prints map coverage, cells visited, boxes and episode length at the time
limit, the steps until every cell was entered (when boxes did not end the episode first), and the
steps one full tour took: whether the learning bar (2x random coverage, or mazes
finished within the limit) is reachable at all on this configuration.
"""

import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import random_probe  # noqa: E402
from envs import maze  # noqa: E402


def tour(layout) -> list[tuple[int, int]]:
    """Cells of a depth-first walk from the start that returns along its path at dead ends."""
    neighbours = {}
    for a, b in layout.openings:
        neighbours.setdefault(a, []).append(b)
        neighbours.setdefault(b, []).append(a)
    path, seen = [layout.start], {layout.start}

    def walk(cell):
        for nxt in sorted(neighbours.get(cell, [])):
            if nxt not in seen:
                seen.add(nxt)
                path.append(nxt)
                walk(nxt)
                path.append(cell)

    walk(layout.start)
    return path


def main():
    a = random_probe.parser().parse_args()
    env = random_probe.make_env(a)
    pitch = env.room_size + maze.GAP_SIZE
    rows, tour_steps = [], []
    for _ in range(a.episodes):
        env.reset()
        targets = tour(env.layout)[1:]
        steps, done, finished_at, all_cells = 0, False, None, None
        while not done:
            if targets:
                r, c = targets[0]
                tx, tz = c * pitch + env.room_size / 2, r * pitch + env.room_size / 2
                pos, heading = env.agent.pos, env.agent.dir
                if math.hypot(tx - pos[0], tz - pos[2]) < 0.5:
                    targets.pop(0)
                    if not targets:
                        finished_at = steps
                    continue
                want = math.atan2(-(tz - pos[2]), tx - pos[0])  # MiniWorld: dir 0 = +x, z grows "down"
                error = (want - heading + math.pi) % (2 * math.pi) - math.pi
                turn = -max(-1.0, min(1.0, math.degrees(error) / a.turn))  # action > 0 turns right
                action = [1.0 if abs(math.degrees(error)) < a.turn else 0.0, 0.0, turn]
            else:
                action = [0.0, 0.0, 1.0]
            _, _, term, trunc, info = env.step(np.array(action))
            steps += 1
            if all_cells is None and env._cells_visited.all():
                all_cells = steps
            done = term or trunc
        rows.append(
            {
                "length": steps,
                **info["episode_log"],
                "steps_to_all_cells": all_cells if all_cells is not None else float("nan"),
            }
        )
        tour_steps.append(finished_at if finished_at is not None else float("nan"))
    out = {k: (float(np.nanmean([r[k] for r in rows])), float(np.nanstd([r[k] for r in rows]))) for k in rows[0]}
    done_tours = [t for t in tour_steps if t == t]
    out["tour_steps"] = (float(np.mean(done_tours)) if done_tours else None, len(done_tours))
    print(json.dumps({"args": vars(a), **out}))


if __name__ == "__main__":
    main()
