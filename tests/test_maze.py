"""Maze Explorer: generation, reward terms, goals, map, actions, observations (envs/maze*.py).

The env tests render with MiniWorld (headless EGL); they share one env (constructing MiniWorld
envs is slow and leaks GL buffers) and reset it with explicit seeds.
"""

from __future__ import annotations

import builtins
import math
import sys

import gymnasium as gym
import numpy as np
import pytest

from envs import maze_layout as L

# --------------------------------------------------------------------------- generation (no GL)


def _all_cells(rows, cols):
    return {(r, c) for r in range(rows) for c in range(cols)}


@pytest.mark.parametrize("rows,cols,seed", [(8, 8, 0), (8, 8, 1), (3, 5, 2), (1, 4, 3), (2, 2, 4), (6, 1, 5)])
def test_perfect_maze_is_a_spanning_tree(rows, cols, seed):
    openings = L.generate_maze(np.random.default_rng(seed), rows, cols, porosity=0.0)
    assert len(openings) == rows * cols - 1
    assert L.reachable_cells(openings, rows, cols) == _all_cells(rows, cols)
    walls = set(L.interior_walls(rows, cols))
    assert openings <= walls  # only adjacent, in-bounds, canonical pairs


def test_full_porosity_opens_every_interior_wall():
    rows, cols = 8, 6
    openings = L.generate_maze(np.random.default_rng(0), rows, cols, porosity=1.0)
    assert openings == frozenset(L.interior_walls(rows, cols))
    assert len(openings) == rows * (cols - 1) + cols * (rows - 1)


def test_porosity_removes_closed_walls_and_keeps_everything_reachable():
    rows, cols = 8, 8
    tree = L.generate_maze(np.random.default_rng(3), rows, cols, porosity=0.0)
    walls = len(L.interior_walls(rows, cols))
    previous = tree
    for p in (0.2, 0.5, 0.8):
        openings = L.generate_maze(np.random.default_rng(3), rows, cols, porosity=p)
        assert openings >= previous  # same seed: same tree, same draws, so nested in p
        assert L.reachable_cells(openings, rows, cols) == _all_cells(rows, cols)
        previous = openings
    half = L.generate_maze(np.random.default_rng(3), rows, cols, porosity=0.5)
    closed = walls - len(tree)
    assert 0.25 * closed < len(half) - len(tree) < 0.75 * closed


def test_generation_is_deterministic_per_seed():
    a = L.generate_maze(np.random.default_rng(11), 8, 8, 0.3)
    b = L.generate_maze(np.random.default_rng(11), 8, 8, 0.3)
    c = L.generate_maze(np.random.default_rng(12), 8, 8, 0.3)
    assert a == b and a != c
    assert L.sample_start_and_goals(np.random.default_rng(5), 8, 8) == L.sample_start_and_goals(
        np.random.default_rng(5), 8, 8
    )


def test_start_and_goal_cells_are_distinct():
    for seed in range(20):
        start, goals = L.sample_start_and_goals(np.random.default_rng(seed), 2, 2)
        assert len(goals) == 3 and len({start, *goals}) == 4
        assert {start, *goals} <= _all_cells(2, 2)
    with pytest.raises(ValueError, match="at least 4"):
        L.sample_start_and_goals(np.random.default_rng(0), 1, 3)


def test_generation_rejects_bad_arguments():
    with pytest.raises(ValueError, match="porosity"):
        L.generate_maze(np.random.default_rng(0), 4, 4, 1.5)
    with pytest.raises(ValueError, match="adjacent"):
        L.opening((0, 0), (1, 1))


# --------------------------------------------------------------------------- reward terms (no GL)


def test_exploration_reward_formula():
    assert L.exploration_reward(9, 3) == pytest.approx(1.0)
    assert L.exploration_reward(3, 3) == pytest.approx(1 / 3)
    assert L.exploration_reward(4, 2) == pytest.approx(1.0)
    assert L.exploration_reward(2, 1) == 2.0  # b = 1: Delta itself
    assert L.exploration_reward(0, 5) == 0.0


def test_proximity_reward_formula():
    assert L.proximity_reward(0.0) == pytest.approx(3.0)  # (10 - 0)^2 * 0.03
    assert L.proximity_reward(5.0) == pytest.approx(0.75)
    assert L.proximity_reward(10.0) == pytest.approx(0.0)
    assert L.proximity_reward(-0.01) == 0.0
    assert L.proximity_reward(10.01) == 0.0
    assert L.proximity_reward(1.0, max_range=4.0, mul=0.5) == pytest.approx(4.5)
    np.testing.assert_allclose(L.proximity_reward(np.array([2.0, 11.0])), [1.92, 0.0])
    assert float(L.proximity_excess(5.0, 0.4, 0.5, 0.1)) == pytest.approx(4.0)
    assert L.total_reward(-10.0, 1.0, 2.0, 50.0, scale=0.5) == pytest.approx(21.5)


def test_mark_visited_counts_new_cells_in_the_blur_square():
    visited = np.zeros((16, 16), dtype=bool)
    assert L.mark_visited(visited, 5, 5, 3) == 9
    assert visited[4:7, 4:7].all() and visited.sum() == 9
    assert L.mark_visited(visited, 5, 5, 3) == 0
    assert L.mark_visited(visited, 5, 6, 3) == 3  # one column further: one new column of 3
    assert L.mark_visited(visited, 0, 0, 3) == 4  # clipped at the corner
    assert L.mark_visited(visited, 10, 10, 1) == 1
    assert L.square_bounds(5, 5, 2, (16, 16)) == (5, 7, 5, 7)


def test_draw_agent_marks_position_and_heading():
    img = np.zeros((32, 32, 3), dtype=np.uint8)
    L.draw_agent(img, 10.5, 10.5, heading=0.0, marker_radius=1, heading_length=4)  # facing +x: right
    assert (img[9:12, 9:12] == L.AGENT_COLOUR).all()
    assert (img[10, 12:16] == L.HEADING_COLOUR).all()
    img = np.zeros((32, 32, 3), dtype=np.uint8)
    L.draw_agent(img, 10.5, 10.5, heading=math.pi / 2, marker_radius=1, heading_length=4)  # facing -z: up
    assert (img[5:9, 10] == L.HEADING_COLOUR).all()
    assert (img[10, 12:16] == 0).all()


def test_proximity_bars_blend_towards_the_colour():
    base = np.full((64, 64, 3), 100, dtype=np.uint8)
    rows, (left, right) = L.bar_slices(64)
    full = L.draw_proximity_bars(base.copy(), (0.0, 1.0, 0.0), 1.0)
    assert (full[rows, left] == (0, 255, 0)).all() and (full[rows, right] == (0, 255, 0)).all()
    mask = np.zeros((64, 64), dtype=bool)
    mask[rows, left] = mask[rows, right] = True
    assert (full[~mask] == 100).all()
    assert left.stop <= 32 <= right.start  # the centre column stays clear
    half = L.draw_proximity_bars(base.copy(), (0.0, 1.0, 0.0), 0.5)
    assert tuple(half[rows, left][0, 0]) == (50, 178, 50)
    assert (L.draw_proximity_bars(base.copy(), (1.0, 0.0, 0.0), 0.0) == base).all()


# --------------------------------------------------------------------------- env (renders)


@pytest.fixture(scope="module")
def env():
    from envs.maze import MazeExplorer

    maze = MazeExplorer(seed=0)
    yield maze
    maze.close()


def _place(env, x, z, heading=0.0):
    env.agent.pos = np.array([x, 0.0, z])
    env.agent.dir = heading


def _park_boxes(env):
    """Move every box far outside proximity range (rewards only; the drawn boxes stay put)."""
    for i, box in enumerate(env.boxes):
        box.pos = np.array([1000.0 + 100 * i, 0.0, 1000.0])


def _map_cell_centre(env, row, col):
    min_x, max_x, min_z, max_z = env._extent
    return min_x + (col + 0.5) * (max_x - min_x) / env.size, min_z + (row + 0.5) * (max_z - min_z) / env.size


def _cell_centre(env, cell):
    pitch = env.room_size + 0.25
    return cell[1] * pitch + env.room_size / 2, cell[0] * pitch + env.room_size / 2


ZERO = np.zeros(3, dtype=np.float32)


def _with_bars(plain, colour, intensity):
    """The 64x64 view with both proximity bars blended by hand: rows 24-39 (64 // 4 high, centred),
    columns 22-23 and 40-41 (64 // 32 wide, 64 // 8 either side of the centre), each pixel
    rint(p + intensity * (255 * colour - p)). Independent of L.bar_slices and L.draw_proximity_bars."""
    out = plain.copy()
    target = 255.0 * np.asarray(colour)
    for cols in (slice(22, 24), slice(40, 42)):
        patch = plain[24:40, cols].astype(np.float64)
        out[24:40, cols] = np.rint(patch + intensity * (target - patch)).astype(np.uint8)
    return out


def test_observation_dict_shapes_and_dtypes(env):
    obs, info = env.reset(seed=1)
    assert set(obs) == {"image", "map"}
    for key in ("image", "map"):
        assert obs[key].shape == (64, 64, 3) and obs[key].dtype == np.uint8
    assert env.observation_space.contains(obs)
    assert env.action_space.shape == (3,) and env.action_space.low.min() == -1 and env.action_space.high.max() == 1
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert isinstance(reward, float) and not terminated and not truncated
    assert set(info["reward_terms"]) == {"baseline", "exploration", "proximity", "goal"}
    assert obs["image"].std() > 5  # a rendered scene, not a blank buffer


def test_same_seed_gives_same_maze_boxes_and_view(env):
    def snapshot():
        obs, _ = env.reset(seed=7)
        boxes = [tuple(b.pos) for b in env.boxes]
        return env.layout, boxes, tuple(env.agent.pos), env.agent.dir, obs["image"].copy()

    first, other, again = snapshot(), (env.reset(seed=8), env.layout)[1], snapshot()
    assert first[:4] == again[:4]
    assert np.array_equal(first[4], again[4])
    assert other != first[0]
    layout = first[0]
    assert len(layout.goals) == 3 and layout.start not in layout.goals and len(set(layout.goals)) == 3
    assert [b.color for b in env.boxes] == ["red", "green", "blue"]
    pitch = env.room_size + 0.25
    for box, cell in zip(env.boxes, layout.goals):  # each box lies inside its goal cell
        assert cell[1] * pitch <= box.pos[0] <= cell[1] * pitch + env.room_size
        assert cell[0] * pitch <= box.pos[2] <= cell[0] * pitch + env.room_size
    assert len(layout.openings) == 63  # default porosity 0: a perfect 8x8 maze


def test_exploration_reward_on_a_scripted_trajectory(env):
    env.reset(seed=2)
    _park_boxes(env)
    start_row, start_col = L.map_cell(*env._agent_map_coords(), (64, 64))
    row, col = (start_row + 20) % 60 + 2, (start_col + 20) % 60 + 2  # far from the start square
    _place(env, *_map_cell_centre(env, row, col))
    _, reward, _, _, info = env.step(ZERO)
    assert info["reward_terms"]["exploration"] == pytest.approx(1.0)  # 9 new cells / 3^2
    assert reward == pytest.approx(-10.0 + 1.0)
    _, reward, _, _, info = env.step(ZERO)
    assert info["reward_terms"]["exploration"] == 0.0 and reward == pytest.approx(-10.0)
    _place(env, *_map_cell_centre(env, row, col + 1))
    _, _, _, _, info = env.step(ZERO)
    assert info["reward_terms"]["exploration"] == pytest.approx(3 / 9)
    _place(env, *_map_cell_centre(env, row + 2, col + 2))  # shares row+1, cols col+1..col+2 with them
    _, _, _, _, info = env.step(ZERO)
    assert info["reward_terms"]["exploration"] == pytest.approx(7 / 9)


def test_proximity_reward_and_bars_on_a_scripted_trajectory(env):
    env.reset(seed=3)
    _park_boxes(env)
    x, z = _cell_centre(env, env.layout.start)
    _place(env, x, z, heading=0.0)
    obs, _, _, _, info = env.step(ZERO)
    assert info["reward_terms"]["proximity"] == 0.0
    assert np.array_equal(obs["image"], env.world.render_obs())  # no box in range: no bars
    red, green = env.boxes[0], env.boxes[1]
    reach = env.agent.radius + red.radius  # proximity_offset s = 0
    red.pos = np.array([x + reach + 2.0, 0.0, z])  # Delta = 2
    green.pos = np.array([x, 0.0, z - reach - 5.0])  # Delta = 5
    obs, reward, _, _, info = env.step(ZERO)
    expected = (10 - 2) ** 2 * 0.03 + (10 - 5) ** 2 * 0.03
    assert info["reward_terms"]["proximity"] == pytest.approx(expected)
    assert reward == pytest.approx(-10.0 + info["reward_terms"]["exploration"] + expected)
    plain = env.world.render_obs()
    assert np.array_equal(obs["image"], _with_bars(plain, (1.0, 0.0, 0.0), 1.0 - 2.0 / 10.0))  # nearest: red
    assert not np.array_equal(obs["image"], plain)
    green.pos = np.array([x, 0.0, z - reach - 1.0])  # green is now nearest
    obs, _, _, _, info = env.step(ZERO)
    assert np.array_equal(obs["image"], _with_bars(env.world.render_obs(), (0.0, 1.0, 0.0), 0.9))
    red.pos = np.array([x + reach + 10.5, 0.0, z])  # out of range
    _, _, _, _, info = env.step(ZERO)
    assert info["reward_terms"]["proximity"] == pytest.approx((10 - 1) ** 2 * 0.03)


def test_goal_collection_and_termination(env):
    env.reset(seed=4)
    boxes = list(env.boxes)
    rewards = []
    for n, box in enumerate(boxes, start=1):
        _place(env, box.pos[0] + env.agent.radius + box.radius + 0.05, box.pos[2], heading=math.pi)
        obs, reward, terminated, truncated, info = env.step(ZERO)
        terms = info["reward_terms"]
        rewards.append(terms["goal"])
        assert reward == pytest.approx(sum(terms.values()))
        assert info["boxes_found"] == n and len(env.boxes) == 3 - n
        assert box not in env.world.entities  # gone: no longer drawn or collided with
        assert terminated == (n == 3) and not truncated
    assert rewards == [50.0, 50.0, 150.0]
    log = info["episode_log"]
    assert log["boxes_found"] == 3.0 and log["success"] == 1.0
    assert all(isinstance(v, float) for v in log.values()) and 0.0 < log["visited_fraction"] <= 1.0


def test_reward_scale_multiplies_the_total(env):
    env.reset(seed=5)
    env.reward_scale = 0.1
    try:
        _, reward, _, _, info = env.step(ZERO)
    finally:
        env.reward_scale = 1.0
    assert reward == pytest.approx(0.1 * sum(info["reward_terms"].values()))


def test_map_marks_visited_cells_and_heading(env):
    obs, _ = env.reset(seed=6)
    _park_boxes(env)
    assert 0 < env.episode_log()["map_coverage"] <= 9 / 64**2  # the start square (under the marker)
    row, col = 30, 30
    _place(env, *_map_cell_centre(env, row, col), heading=0.0)  # facing +x: right on the map
    obs, _, _, _, _ = env.step(ZERO)
    m = obs["map"]
    assert (m[row - 1 : row + 2, col - 1 : col + 2] == L.AGENT_COLOUR).all()
    assert (m[row, col + 2 : col + 6] == L.HEADING_COLOUR).all()
    _place(env, *_map_cell_centre(env, 10, 40), heading=math.pi / 2)  # facing -z: up on the map
    obs, _, _, _, _ = env.step(ZERO)
    m = obs["map"]
    assert (m[row - 1 : row + 2, col - 1 : col + 2] == 255).all()  # the old square stays visited
    assert (m[row, col + 3 : col + 6] == 0).all()  # the old heading line is gone
    assert (m[5:9, 40] == L.HEADING_COLOUR).all()
    assert (m[9:12, 39:42] == L.AGENT_COLOUR).all()
    assert set(np.unique(m)) <= {0, 255}


def test_action_semantics(env):
    env.reset(seed=9)
    _park_boxes(env)
    x, z = _cell_centre(env, env.layout.start)
    fwd, back_fraction = env.forward_step, env.back_fraction

    def moved(action, heading=0.0):
        _place(env, x, z, heading)
        before = env.agent.pos.copy()
        env.step(np.asarray(action, dtype=np.float32))
        return env.agent.pos - before, env.agent.dir - heading

    d, turn = moved([0.6, 0, 0])
    np.testing.assert_allclose(d, [0.6 * fwd, 0, 0], atol=1e-9)
    assert turn == 0.0
    d_back, _ = moved([-0.6, 0, 0])
    np.testing.assert_allclose(d_back, [-0.6 * fwd * back_fraction, 0, 0], atol=1e-9)
    assert np.linalg.norm(d_back) < np.linalg.norm(d)
    d, turn = moved([0, 1.0, 0])  # strafe right while facing +x: towards +z
    np.testing.assert_allclose(d, [0, 0, env.strafe_step], atol=1e-9)
    assert turn == 0.0
    d, turn = moved([0, -0.5, 0], heading=math.pi / 2)  # facing -z, strafe left: towards -x
    np.testing.assert_allclose(d, [-0.5 * env.strafe_step, 0, 0], atol=1e-9)
    d, turn = moved([0, 0, 1.0])  # turn right: clockwise from above, heading angle decreases
    np.testing.assert_allclose(d, 0, atol=1e-12)
    assert turn == pytest.approx(-math.radians(env.turn_step))
    d, turn = moved([0, 0, -0.5])
    np.testing.assert_allclose(d, 0, atol=1e-12)
    assert turn == pytest.approx(math.radians(0.5 * env.turn_step))
    d, _ = moved([5.0, 0, 0])  # actions are clipped to [-1, 1]
    assert np.linalg.norm(d) == pytest.approx(fwd)
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2))


def test_walls_stop_the_agent(env):
    env.reset(seed=10)
    _park_boxes(env)
    r, c = env.layout.start
    headings = {(0, 1): 0.0, (-1, 0): math.pi / 2, (0, -1): math.pi, (1, 0): -math.pi / 2}
    closed = [
        (dr, dc)
        for dr, dc in headings
        if not (0 <= r + dr < 8 and 0 <= c + dc < 8) or L.opening((r, c), (r + dr, c + dc)) not in env.layout.openings
    ]
    assert closed
    x, z = _cell_centre(env, (r, c))
    pitch = env.room_size + 0.25
    for dr, dc in closed:
        _place(env, x, z, headings[(dr, dc)])
        for _ in range(30):  # 4.5 units of forward steps against a wall 1.5 units away
            env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
        px, pz = env.agent.pos[0], env.agent.pos[2]
        lo_x, lo_z = c * pitch + env.agent.radius, r * pitch + env.agent.radius
        assert lo_x - 1e-9 <= px <= lo_x + env.room_size - 2 * env.agent.radius + 1e-9
        assert lo_z - 1e-9 <= pz <= lo_z + env.room_size - 2 * env.agent.radius + 1e-9
        assert abs(px - x) + abs(pz - z) > 1.0  # it did walk up to the wall


def test_gym_make_and_time_limit(env):
    import envs.maze  # noqa: F401  (registers MazeExplorer-v0)

    made = gym.make("MazeExplorer-v0", porosity=0.5, time_limit=5, seed=3)
    try:
        obs, _ = made.reset()
        assert made.observation_space.contains(obs)
        env.porosity = 0.5
        try:
            env.reset(seed=3)  # constructor seed = seed of the first reset
        finally:
            env.porosity = 0.0
        assert made.unwrapped.layout == env.layout
        assert len(env.layout.openings) > 63
        for t in range(1, 6):
            obs, reward, terminated, truncated, info = made.step(np.zeros(3, dtype=np.float32))
            assert truncated == (t == 5) and not terminated
        assert set(info["episode_log"]) == {"boxes_found", "visited_fraction", "map_coverage", "success"}
        assert info["episode_log"]["success"] == 0.0
    finally:
        made.close()


def test_constructor_validates_keys():
    from envs.maze import MazeExplorer

    with pytest.raises(ValueError, match="maze.porosity"):
        MazeExplorer(porosity=2.0)
    with pytest.raises(ValueError, match="num_rows"):
        MazeExplorer(num_rows=1, num_cols=2)


def test_clear_error_when_miniworld_is_missing(monkeypatch):
    from envs import maze

    monkeypatch.setitem(sys.modules, "miniworld", None)
    with pytest.raises(ImportError, match=r'pip install miniworld "pyglet<2"'):
        maze._load_miniworld(use_cache=False)


def test_clear_error_when_opengl_is_missing(monkeypatch):
    from envs import maze

    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "miniworld":
            raise ImportError('Library "EGL" not found.')
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    with pytest.raises(maze.MazeRenderError, match="libegl1"):
        maze._load_miniworld(use_cache=False)
