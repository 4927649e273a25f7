"""The paper's maze figures (Appendix "Maze Images").

    python scripts/maze_images.py --out figures/ [--seed 0] [--pixels 384]

Writes two PNGs into ``--out``:

* ``maze_porosity_grid.png``: MiniWorld top-down views of 8x8 mazes at porosity 0, 0.1, 0.2, 0.4,
  0.6 and 0.8 (figure "maze porosity grid"). All six use the same seed, so they share the
  backtracker's spanning tree and the random draws per wall: a higher porosity removes a superset
  of the walls a lower one removes.
* ``maze_example_view.png``: an agent observation (left) beside its map observation (right)
  while a scripted walk along the maze path has a box ahead (figure "example view"), both upscaled without smoothing.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np
from PIL import Image, ImageDraw, ImageFont

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from envs.maze import MazeExplorer  # noqa: E402

POROSITIES = (0.0, 0.1, 0.2, 0.4, 0.6, 0.8)


def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def _captioned(image: np.ndarray, caption: str, pixels: int) -> Image.Image:
    tile = Image.fromarray(image).resize((pixels, pixels), Image.NEAREST)
    pad = max(24, pixels // 10)
    canvas = Image.new("RGB", (pixels, pixels + pad), "white")
    canvas.paste(tile, (0, 0))
    draw = ImageDraw.Draw(canvas)
    font = _font(int(pad * 0.6))
    width = draw.textlength(caption, font=font)
    draw.text(((pixels - width) / 2, pixels + pad * 0.15), caption, fill="black", font=font)
    return canvas


def _grid(tiles: list[Image.Image], cols: int, margin: int = 12) -> Image.Image:
    rows = (len(tiles) + cols - 1) // cols
    w, h = tiles[0].size
    out = Image.new("RGB", (cols * w + (cols + 1) * margin, rows * h + (rows + 1) * margin), "white")
    for i, tile in enumerate(tiles):
        r, c = divmod(i, cols)
        out.paste(tile, (margin + c * (w + margin), margin + r * (h + margin)))
    return out


def porosity_grid(env: MazeExplorer, seed: int, pixels: int) -> Image.Image:
    tiles = []
    for porosity in POROSITIES:
        env.porosity = porosity
        env.reset(seed=seed)
        tiles.append(_captioned(env.top_view(pixels), f"Porosity {porosity:.1f}", pixels))
    return _grid(tiles, cols=3)


def _cell_path(env: MazeExplorer, start, goal) -> list:
    """Cells from ``start`` to ``goal`` through the maze's openings (breadth-first search)."""
    neighbours = {}
    for a, b in env.layout.openings:
        neighbours.setdefault(a, []).append(b)
        neighbours.setdefault(b, []).append(a)
    parent, frontier = {start: None}, [start]
    while frontier and goal not in parent:
        nxt = []
        for cell in frontier:
            for other in neighbours.get(cell, []):
                if other not in parent:
                    parent[other] = cell
                    nxt.append(other)
        frontier = nxt
    path, cell = [], goal
    while cell is not None:
        path.append(cell)
        cell = parent[cell]
    return path[::-1]


def example_view(env: MazeExplorer, seed: int, pixels: int, max_steps: int = 1500) -> Image.Image:
    """Follow the maze path towards the boxes; snapshot when a box is ahead and its bars show."""
    env.porosity = 0.2
    obs, _ = env.reset(seed=seed)
    pitch = env.room_size + 0.25
    waypoints = []
    cell = env.layout.start
    for goal in env.layout.goals:
        waypoints += _cell_path(env, cell, goal)[1:]
        cell = goal
    chosen, step = None, 0
    for cell in waypoints:
        target = np.array([(cell[1] + 0.5) * pitch - 0.125, (cell[0] + 0.5) * pitch - 0.125])
        while step < max_steps:
            pos = env.agent.pos[[0, 2]]
            if np.linalg.norm(target - pos) < 0.5:
                break
            want = math.atan2(-(target[1] - pos[1]), target[0] - pos[0])
            diff = (want - env.agent.dir + math.pi) % (2 * math.pi) - math.pi
            turn = float(np.clip(-diff / math.radians(env.turn_step), -1.0, 1.0))
            forward = 1.0 if abs(diff) < 0.4 else 0.0
            obs, _, terminated, _, info = env.step(np.array([forward, 0.0, turn], dtype=np.float32))
            step += 1
            for box in env.boxes:
                offset = box.pos[[0, 2]] - env.agent.pos[[0, 2]]
                bearing = math.atan2(-offset[1], offset[0])
                ahead = abs((bearing - env.agent.dir + math.pi) % (2 * math.pi) - math.pi) < 0.35
                if ahead and 1.5 < np.linalg.norm(offset) < 3.5 and step > 100 and chosen is None:
                    chosen = obs
            if terminated:
                break
        if chosen is not None:
            break
    obs = chosen if chosen is not None else obs
    tiles = [
        _captioned(obs["image"], "Agent's visual observation", pixels),
        _captioned(obs["map"], "Agent's map observation", pixels),
    ]
    return _grid(tiles, cols=2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="directory for the PNGs (created if missing)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pixels", type=int, default=384, help="side of each panel in pixels")
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    env = MazeExplorer(seed=args.seed)
    grid_path = os.path.join(args.out, "maze_porosity_grid.png")
    porosity_grid(env, args.seed, args.pixels).save(grid_path)
    view_path = os.path.join(args.out, "maze_example_view.png")
    example_view(env, args.seed, args.pixels).save(view_path)
    env.close()
    print(grid_path)
    print(view_path)


if __name__ == "__main__":
    main()
