"""Pure maze logic for the Maze Explorer (``envs/maze.py``): no OpenGL, numpy only.

Everything here is a small function of its arguments so it can be unit-tested without a
renderer: maze generation (recursive backtracking plus porosity), start/goal cell sampling,
the reward terms of the paper's Appendix "MiniWorld Environment and Reward Scheme", and the
numpy drawing of the visitation map and the proximity bars.

Conventions
-----------
* A cell is ``(row, col)``; ``row`` grows with MiniWorld's ``z`` axis (down in a top view),
  ``col`` with its ``x`` axis (right in a top view).
* An opening is an unordered pair of 4-adjacent cells stored as a sorted tuple
  ``((r0, c0), (r1, c1))`` with ``(r0, c0) < (r1, c1)``; a maze is a ``frozenset`` of openings.
* Map images are ``uint8 [H, W, 3]``; map cells (pixels) are indexed ``[row, col]`` the same way.
"""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np

Cell = tuple[int, int]
Opening = tuple[Cell, Cell]

# Map colours (uint8 RGB).
VISITED_COLOUR = (255, 255, 255)
AGENT_COLOUR = (255, 0, 0)
HEADING_COLOUR = (0, 255, 0)

_STEPS = ((-1, 0), (1, 0), (0, -1), (0, 1))


# --------------------------------------------------------------------------- maze generation


def opening(a: Cell, b: Cell) -> Opening:
    """The canonical (sorted) opening between two adjacent cells."""
    if abs(a[0] - b[0]) + abs(a[1] - b[1]) != 1:
        raise ValueError(f"cells {a} and {b} are not 4-adjacent")
    return (a, b) if a < b else (b, a)


def interior_walls(num_rows: int, num_cols: int) -> list[Opening]:
    """Every wall segment between two adjacent cells, in a fixed (sorted) order.

    There are ``num_rows * (num_cols - 1) + num_cols * (num_rows - 1)`` of them.
    """
    walls = []
    for r in range(num_rows):
        for c in range(num_cols):
            if c + 1 < num_cols:
                walls.append(((r, c), (r, c + 1)))
            if r + 1 < num_rows:
                walls.append(((r, c), (r + 1, c)))
    walls.sort()
    return walls


def generate_maze(rng: np.random.Generator, num_rows: int, num_cols: int, porosity: float = 0.0) -> frozenset[Opening]:
    """A random maze as a set of openings.

    Recursive backtracking (an iterative depth-first search from cell ``(0, 0)`` that steps to a
    uniformly random unvisited neighbour and backtracks at dead ends) carves a spanning tree:
    ``num_rows * num_cols - 1`` openings and every cell reachable from every other. Then every
    wall segment the backtracker left closed is removed independently with probability
    ``porosity``: ``0`` keeps the perfect maze (one path between any two cells), ``1`` removes every
    interior wall. Removing walls never disconnects anything, so every cell stays reachable.
    """
    if num_rows < 1 or num_cols < 1:
        raise ValueError(f"maze needs at least one row and column, got {num_rows}x{num_cols}")
    if not 0.0 <= porosity <= 1.0:
        raise ValueError(f"porosity must lie in [0, 1], got {porosity}")
    visited = np.zeros((num_rows, num_cols), dtype=bool)
    openings: set[Opening] = set()
    stack: list[Cell] = [(0, 0)]
    visited[0, 0] = True
    while stack:
        r, c = stack[-1]
        neighbours = [
            (r + dr, c + dc)
            for dr, dc in _STEPS
            if 0 <= r + dr < num_rows and 0 <= c + dc < num_cols and not visited[r + dr, c + dc]
        ]
        if not neighbours:
            stack.pop()
            continue
        nxt = neighbours[int(rng.integers(len(neighbours)))]
        openings.add(opening((r, c), nxt))
        visited[nxt] = True
        stack.append(nxt)
    closed = [w for w in interior_walls(num_rows, num_cols) if w not in openings]
    if closed:
        remove = rng.random(len(closed)) < porosity
        openings.update(w for w, gone in zip(closed, remove) if gone)
    return frozenset(openings)


def reachable_cells(openings: Iterable[Opening], num_rows: int, num_cols: int, start: Cell = (0, 0)) -> set[Cell]:
    """Cells reachable from ``start`` through ``openings`` (breadth-first search)."""
    adjacency: dict[Cell, list[Cell]] = {(r, c): [] for r in range(num_rows) for c in range(num_cols)}
    for a, b in openings:
        adjacency[a].append(b)
        adjacency[b].append(a)
    seen = {start}
    frontier = [start]
    while frontier:
        nxt = []
        for cell in frontier:
            for other in adjacency[cell]:
                if other not in seen:
                    seen.add(other)
                    nxt.append(other)
        frontier = nxt
    return seen


def sample_start_and_goals(
    rng: np.random.Generator, num_rows: int, num_cols: int, num_goals: int = 3
) -> tuple[Cell, tuple[Cell, ...]]:
    """A uniformly random start cell and ``num_goals`` distinct goal cells, none of them the start."""
    num_cells = num_rows * num_cols
    if num_cells < num_goals + 1:
        raise ValueError(
            f"a {num_rows}x{num_cols} maze has {num_cells} cells; {num_goals} goals plus a start cell "
            f"need at least {num_goals + 1}"
        )
    picks = rng.choice(num_cells, size=num_goals + 1, replace=False)
    cells = [(int(i) // num_cols, int(i) % num_cols) for i in picks]
    return cells[0], tuple(cells[1:])


# --------------------------------------------------------------------------- reward terms


def exploration_reward(delta: float, blur: int) -> float:
    """Paper: ``delta / b**2`` if ``b > 1`` else ``delta`` (``delta`` = newly visited map cells)."""
    return float(delta) / blur**2 if blur > 1 else float(delta)


def proximity_excess(dist, agent_radius: float, box_radius: float, offset: float):
    """The paper's ``Delta = dist - (r_agent + r_box + s)`` (world units; arrays broadcast)."""
    if isinstance(dist, (int, float)):
        return float(dist) - (agent_radius + box_radius + offset)
    return np.asarray(dist, dtype=np.float64) - (agent_radius + box_radius + offset)


def proximity_reward(excess, max_range: float = 10.0, mul: float = 0.03):
    """Paper: ``(range - Delta)**2 * p_mul`` for ``0 <= Delta <= range``, else 0 (per box).

    ``excess`` is ``Delta`` from :func:`proximity_excess`; scalar in, float out; array in, array out.
    """
    if isinstance(excess, (int, float)):
        return (max_range - excess) ** 2 * mul if 0.0 <= excess <= max_range else 0.0
    excess = np.asarray(excess, dtype=np.float64)
    inside = (excess >= 0.0) & (excess <= max_range)
    out = np.where(inside, (max_range - excess) ** 2 * mul, 0.0)
    return float(out) if out.ndim == 0 else out


def total_reward(baseline: float, exploration: float, proximity: float, goal: float, scale: float = 1.0) -> float:
    """``scale * (baseline + exploration + proximity + goal)``."""
    return float(scale * (baseline + exploration + proximity + goal))


# --------------------------------------------------------------------------- visitation map


def square_bounds(row: int, col: int, blur: int, shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """``(r0, r1, c0, c1)``: the ``blur x blur`` square of map cells centred on ``(row, col)``.

    For even ``blur`` the extra row/column lies after the centre. Clipped to the map.
    """
    r0 = row - (blur - 1) // 2
    c0 = col - (blur - 1) // 2
    return max(r0, 0), min(r0 + blur, shape[0]), max(c0, 0), min(c0 + blur, shape[1])


def mark_visited(visited: np.ndarray, row: int, col: int, blur: int) -> int:
    """Mark the ``blur x blur`` square around ``(row, col)`` visited; return how many were new."""
    r0, r1, c0, c1 = square_bounds(row, col, blur, visited.shape)
    patch = visited[r0:r1, c0:c1]
    delta = int(patch.size - np.count_nonzero(patch))
    patch[...] = True
    return delta


def world_to_map(
    x: float, z: float, extent: tuple[float, float, float, float], shape: tuple[int, int]
) -> tuple[float, float]:
    """Continuous map coordinates ``(v, u)`` (row, col in pixel units) of world point ``(x, z)``.

    ``extent`` is ``(min_x, max_x, min_z, max_z)`` of the maze; it spans the whole map.
    """
    min_x, max_x, min_z, max_z = extent
    u = (x - min_x) / (max_x - min_x) * shape[1]
    v = (z - min_z) / (max_z - min_z) * shape[0]
    return v, u


def map_cell(v: float, u: float, shape: tuple[int, int]) -> tuple[int, int]:
    """The map cell containing continuous map coordinates ``(v, u)``, clipped to the map."""
    return min(max(int(math.floor(v)), 0), shape[0] - 1), min(max(int(math.floor(u)), 0), shape[1] - 1)


def draw_agent(
    map_image: np.ndarray, v: float, u: float, heading: float, marker_radius: int = 1, heading_length: int = 4
) -> np.ndarray:
    """Draw the agent (a ``(2 r + 1)``-square in ``AGENT_COLOUR``) and its heading in place.

    ``heading`` is MiniWorld's ``agent.dir`` (radians, counter-clockwise seen from above; 0 faces
    +x): the forward direction on the map is ``(d_row, d_col) = (-sin, cos)``. The heading is a line
    of ``heading_length`` pixels in ``HEADING_COLOUR`` starting just past the marker.
    """
    h, w = map_image.shape[:2]
    row, col = map_cell(v, u, (h, w))
    d_row, d_col = -math.sin(heading), math.cos(heading)
    for k in range(marker_radius + 1, marker_radius + 1 + heading_length):
        r, c = math.floor(v + d_row * k), math.floor(u + d_col * k)
        if 0 <= r < h and 0 <= c < w:
            map_image[r, c] = HEADING_COLOUR
    map_image[
        max(row - marker_radius, 0) : row + marker_radius + 1, max(col - marker_radius, 0) : col + marker_radius + 1
    ] = AGENT_COLOUR
    return map_image


# --------------------------------------------------------------------------- proximity bars


def bar_slices(size: int) -> tuple[slice, tuple[slice, slice]]:
    """Rows and the two column ranges of the proximity bars in a ``size x size`` image.

    Two vertical bars, ``size // 4`` high and ``max(1, size // 32)`` wide, centred vertically and
    placed ``size // 8`` pixels left and right of the image centre (so the view ahead stays clear).
    """
    height, width, gap = max(1, size // 4), max(1, size // 32), max(1, size // 8)
    centre = size // 2
    rows = slice(centre - height // 2, centre - height // 2 + height)
    left = slice(centre - gap - width, centre - gap)
    right = slice(centre + gap, centre + gap + width)
    return rows, (left, right)


def draw_proximity_bars(image: np.ndarray, colour: tuple[float, float, float], intensity: float) -> np.ndarray:
    """Blend the two bars towards ``colour`` (RGB in [0, 1]) by ``intensity`` in [0, 1], in place.

    ``intensity = 1`` paints the bars exactly ``colour``; ``0`` leaves the image unchanged, so the bars
    fade in continuously as the agent enters a box's range.
    """
    intensity = float(np.clip(intensity, 0.0, 1.0))
    rows, cols = bar_slices(image.shape[0])
    target = np.asarray(colour, dtype=np.float32) * 255.0
    for col in cols:
        patch = image[rows, col].astype(np.float32)
        image[rows, col] = np.rint(patch + intensity * (target - patch)).astype(np.uint8)
    return image
