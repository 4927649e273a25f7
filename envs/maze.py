"""Maze Explorer: the paper's MiniWorld maze with three goal boxes, porosity, a visitation map and
shaped rewards (Appendix "MiniWorld Environment and Reward Scheme").

Gymnasium id ``MazeExplorer-v0`` (registered when this module is imported); ``gymnasium.make``
keyword arguments are the constructor's. ``make_env("maze", ...)`` builds it from the config's
``maze:`` block.

World
-----
An ``num_rows x num_cols`` grid of square cells (MiniWorld rooms of side ``room_size`` world
units, 0.25 units apart as in MiniWorld's ``Maze``), joined by full-width openings. Each
``reset`` draws a new maze with recursive backtracking, removes each remaining interior wall with
probability ``porosity`` (``envs.maze_layout.generate_maze``), puts the agent at a random cell
(random position and heading inside it) and a red, a green and a blue box in three other distinct
cells. All distances in this module are MiniWorld world units (the agent's radius is 0.4, a box's
0.57, a cell is ``room_size`` = 3 wide, an 8x8 maze 25.75 across).

Actions
-------
``Box(-1, 1, (3,))``: ``[forward/back, strafe, turn]``.

* ``a[0] >= 0`` moves forward ``a[0] * forward_step``; ``a[0] < 0`` moves back
  ``|a[0]| * forward_step * back_fraction`` (the paper's attenuated backward step).
* ``a[1] > 0`` strafes right, ``< 0`` left, ``|a[1]| * strafe_step``, heading unchanged.
* ``a[2] > 0`` turns right (clockwise seen from above), ``< 0`` left, ``|a[2]| * turn_step`` degrees.

Forward and strafe form one displacement that MiniWorld's collision test (``intersect``: walls and
boxes) accepts or rejects; a rejected diagonal move falls back to its forward part, then its strafe
part, so the agent slides along walls instead of sticking. The turn is applied after the move.

Observation
-----------
``{"image": uint8 [size, size, 3], "map": uint8 [size, size, 3]}`` (``map`` only with
``use_map=True``).

* ``image``: MiniWorld's forward camera. While an unfound box lies within proximity range, two
  vertical bars in the centre of the image blend towards the colour of the nearest such box with
  intensity ``1 - Delta / proximity_range`` (1 touching it, 0 at the edge of the range).
* ``map``: the maze's extent (``min_x..max_x`` across, ``min_z..max_z`` down, as MiniWorld's top
  view) on a ``size x size`` grid of map cells. Visited map cells are white (255), unvisited black
  (0); the agent is a red square (3x3 at size 64) and its heading a green line (4 pixels at size
  64) ahead of it. Drawn in numpy.

Reward (per step, then multiplied by ``reward_scale``)
-----------------------------------------------------
``baseline_reward + exploration + proximity + goal``:

* exploration: each step marks the ``blur x blur`` square of map cells around the agent visited;
  with ``Delta_t`` the number newly marked, ``Delta_t / blur**2`` if ``blur > 1`` else ``Delta_t``;
* proximity: for each unfound box, with ``Delta = dist - (r_agent + r_box + proximity_offset)``
  (``dist`` the centre-to-centre distance in world units, through walls, like a radio signal),
  ``(proximity_range - Delta)**2 * proximity_mul`` when ``0 <= Delta <= proximity_range``, else 0;
* goal: a box is found when ``dist < r_agent + r_box + 1.1 * max(forward_step, strafe_step)``
  (MiniWorld's "near"; boxes are solid, so the agent finds one by walking into it). It then
  disappears; ``goal_reward`` for each of the first two, ``final_goal_reward`` for the third.

Proximity counts the boxes still unfound after this step's goal check.

Paper discrepancy: the appendix says the per-step baseline is -10 *and* that an episode's return
lies in ``[-T, 0]`` for time limit ``T``. Both cannot hold: with a -10 baseline and no bonus the
return is ``-10 T``, and the goal rewards alone add up to ``50 + 50 + 150 = 250 > 0``. We implement
the formulas as written (baseline -10, goals 50/50/150); ``reward_scale`` (e.g. 0.1) rescales the
total when a bounded return is wanted. The appendix leaves the blur ``b``, the offset ``s`` and the
step sizes open: defaults here are ``blur=3``, ``proximity_offset=0`` and MiniWorld's own
``forward_step=0.15`` / ``turn_step=15``.

Episode end: ``terminated`` when all three boxes are found, ``truncated`` after ``time_limit``
steps. On that step ``info["episode_log"]`` holds ``boxes_found``, ``visited_fraction`` (fraction
of maze cells entered), ``map_coverage`` (fraction of map cells marked) and ``success``;
``episode_log()`` returns the same at any time (for a wrapper that truncates earlier). Each step's
``info["reward_terms"]`` holds the unscaled components.

Rendering needs OpenGL: MiniWorld is imported lazily with pyglet in headless (EGL) mode, so no
display is needed. Missing packages or drivers raise ``ImportError``/``MazeRenderError`` naming
the fix. Do not use dm_control's EGL rendering in the same process (both fail with
``GLException``). Construct an env once and reset it many times: each construction allocates
GL buffers that are not freed.
"""

from __future__ import annotations

import contextlib
import io
import math
import sys
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs import maze_layout as layout_lib

INSTALL_HINT = 'the maze suite needs MiniWorld with pyglet 1.x: pip install miniworld "pyglet<2"'
GL_HINT = (
    "MiniWorld renders with OpenGL through a headless EGL context and could not get one ({cause}). "
    "Install the Mesa EGL/OpenGL libraries (Debian/Ubuntu: apt-get install -y libegl1 libegl-mesa0 "
    "libgl1 libgl1-mesa-dri libglu1-mesa libopengl0) or an NVIDIA driver with EGL, and do not render "
    "dm_control with EGL in the same process."
)

GAP_SIZE = 0.25  # distance between neighbouring cells, as in MiniWorld's Maze
BOX_COLOURS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("red", (1.0, 0.0, 0.0)),
    ("green", (0.0, 1.0, 0.0)),
    ("blue", (0.0, 0.0, 1.0)),
)


class MazeRenderError(RuntimeError):
    """OpenGL (headless EGL) is not available, so MiniWorld cannot render."""


@dataclass(frozen=True)
class MazeLayout:
    """One episode's maze: the openings between cells, the start cell and the goal cells."""

    num_rows: int
    num_cols: int
    openings: frozenset
    start: tuple[int, int]
    goals: tuple[tuple[int, int], ...]


# --------------------------------------------------------------------------- lazy MiniWorld


_MINIWORLD: dict[str, Any] | None = None
_WORLD_CLASS = None


def _load_miniworld(use_cache: bool = True) -> dict[str, Any]:
    """Import MiniWorld headless; clear errors when it, pyglet 1.x or OpenGL is missing."""
    global _MINIWORLD
    if use_cache and _MINIWORLD is not None:
        return _MINIWORLD
    try:
        import pyglet
    except ImportError as exc:
        raise ImportError(INSTALL_HINT) from exc
    if int(str(pyglet.version).split(".")[0]) >= 2:
        raise ImportError(f"pyglet {pyglet.version} is installed but MiniWorld needs pyglet < 2; {INSTALL_HINT}")
    if "miniworld.miniworld" not in sys.modules:
        pyglet.options["headless"] = True  # must precede pyglet.window / pyglet.gl, i.e. miniworld
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            import miniworld  # noqa: F401  (also registers MiniWorld-* gymnasium ids)
            from miniworld import entity, opengl
            from miniworld.miniworld import MiniWorldEnv
            from miniworld.params import DEFAULT_PARAMS
            from pyglet import gl
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] in ("miniworld", "pyglet"):
            raise ImportError(f"{INSTALL_HINT} ({exc})") from exc
        raise
    except Exception as exc:  # pyglet raises ImportError/ValueError/... when EGL cannot load
        raise MazeRenderError(GL_HINT.format(cause=f"{type(exc).__name__}: {exc}")) from exc
    modules = {
        "MiniWorldEnv": MiniWorldEnv,
        "Box": entity.Box,
        "FrameBuffer": opengl.FrameBuffer,
        "DEFAULT_PARAMS": DEFAULT_PARAMS,
        "gl": gl,
    }
    if use_cache:
        _MINIWORLD = modules
    return modules


def _world_class():
    """The MiniWorld scene class (defined on first use so importing this module needs no GL)."""
    global _WORLD_CLASS
    if _WORLD_CLASS is not None:
        return _WORLD_CLASS
    mw = _load_miniworld()
    gl = mw["gl"]

    class GoalBox(mw["Box"]):
        """A box that never moves: drawn from the static display list, not every frame."""

        @property
        def is_static(self):
            return True

    class World(mw["MiniWorldEnv"]):
        """MiniWorld scene built from a :class:`MazeLayout`; the outer env drives it directly.

        Uses its own display list id: stock MiniWorld hard-codes list 1, which every env of a
        process shares (pyglet contexts share object space), so two stock envs draw each
        other's mazes.
        """

        def __init__(self, size: int, room_size: float, forward_step: float):
            self.plan = MazeLayout(1, 1, frozenset(), (0, 0), ())  # cheap scene for the base __init__'s reset
            self.room_size = float(room_size)
            self.cell_rooms: dict = {}
            self.boxes: list = []
            self._list_id = 0
            params = mw["DEFAULT_PARAMS"].no_random()
            params.set("forward_step", float(forward_step))
            with contextlib.redirect_stdout(io.StringIO()):  # silence "Falling back to num_samples"
                super().__init__(
                    max_episode_steps=2**31 - 1,
                    obs_width=size,
                    obs_height=size,
                    window_width=size,  # small: the human-view frame buffer is never used
                    window_height=size,
                    params=params,
                    domain_rand=False,
                )

        def _gen_world(self):
            plan = self.plan
            pitch = self.room_size + GAP_SIZE
            rooms = {}
            for r in range(plan.num_rows):
                for c in range(plan.num_cols):
                    rooms[(r, c)] = self.add_rect_room(
                        min_x=c * pitch,
                        max_x=c * pitch + self.room_size,
                        min_z=r * pitch,
                        max_z=r * pitch + self.room_size,
                        wall_tex="brick_wall",
                    )
            for a, b in sorted(plan.openings):
                room_a, room_b = rooms[a], rooms[b]
                if a[0] == b[0]:  # same row: neighbours along x, the opening spans the z extent
                    self.connect_rooms(room_a, room_b, min_z=room_a.min_z, max_z=room_a.max_z)
                else:
                    self.connect_rooms(room_a, room_b, min_x=room_a.min_x, max_x=room_a.max_x)
            self.cell_rooms = rooms
            self.place_agent(room=rooms[plan.start])
            self.boxes = [
                self.place_entity(GoalBox(color=name), room=rooms[cell])
                for (name, _), cell in zip(BOX_COLOURS, plan.goals)
            ]

        def _render_static(self):
            if not self._list_id:
                list_id = gl.glGenLists(1)
                if list_id == 1:  # leave name 1 to stock MiniWorld envs in the same process
                    list_id = gl.glGenLists(1)
                self._list_id = list_id
            gl.glNewList(self._list_id, gl.GL_COMPILE)
            # Stock MiniWorld passes `*light_pos + [1]` with a numpy light_pos, i.e. a directional
            # light along light_pos + 1 (w = 0); keep that so the scene looks the same.
            light = [float(v) + 1.0 for v in self.light_pos] + [0.0]
            gl.glLightfv(gl.GL_LIGHT0, gl.GL_POSITION, (gl.GLfloat * 4)(*light))
            gl.glLightfv(gl.GL_LIGHT0, gl.GL_AMBIENT, (gl.GLfloat * 4)(*[float(v) for v in self.light_ambient]))
            gl.glLightfv(gl.GL_LIGHT0, gl.GL_DIFFUSE, (gl.GLfloat * 4)(*[float(v) for v in self.light_color]))
            gl.glEnable(gl.GL_LIGHTING)
            gl.glEnable(gl.GL_LIGHT0)
            gl.glShadeModel(gl.GL_SMOOTH)
            gl.glEnable(gl.GL_COLOR_MATERIAL)
            gl.glColorMaterial(gl.GL_FRONT_AND_BACK, gl.GL_AMBIENT_AND_DIFFUSE)
            gl.glEnable(gl.GL_TEXTURE_2D)
            for room in self.rooms:
                room._render()
            for ent in self.entities:
                if ent.is_static:
                    ent.render()
            gl.glEndList()

        def _render_world(self, frame_buffer, render_agent):
            gl.glCallList(self._list_id)
            for ent in self.entities:
                if ent is not self.agent and not ent.is_static:
                    ent.render()
            if render_agent:
                self.agent.render()
            return frame_buffer.resolve()

        def remove_box(self, box):
            """Take a found box out of the scene (collisions and drawing)."""
            self.entities.remove(box)
            self.shadow_window.switch_to()
            self._render_static()

        def release(self):
            if self._list_id:
                self.shadow_window.switch_to()
                gl.glDeleteLists(self._list_id, 1)
                self._list_id = 0

    _WORLD_CLASS = World
    return World


# --------------------------------------------------------------------------- the env


class MazeExplorer(gym.Env):
    """The paper's Maze Explorer on MiniWorld (see the module docstring for every detail)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        *,
        num_rows: int = 8,
        num_cols: int = 8,
        room_size: float = 3.0,
        porosity: float = 0.0,
        time_limit: int = 4096,
        size: int = 64,
        use_map: bool = True,
        forward_step: float = 0.15,
        back_fraction: float = 0.5,
        strafe_step: float = 0.15,
        turn_step: float = 15.0,
        baseline_reward: float = -10.0,
        blur: int = 3,
        proximity_range: float = 10.0,
        proximity_offset: float = 0.0,
        proximity_mul: float = 0.03,
        goal_reward: float = 50.0,
        final_goal_reward: float = 150.0,
        reward_scale: float = 1.0,
        seed: int | None = None,
        render_mode: str | None = None,
    ):
        def check(ok: bool, key: str, value, need: str):
            if not ok:
                raise ValueError(f"maze.{key} = {value!r}: must be {need}")

        check(int(num_rows) >= 1 and int(num_cols) >= 1, "num_rows/num_cols", (num_rows, num_cols), ">= 1")
        check(
            int(num_rows) * int(num_cols) >= len(BOX_COLOURS) + 1,
            "num_rows*num_cols",
            (num_rows, num_cols),
            f">= {len(BOX_COLOURS) + 1} (a start cell and three goal cells)",
        )
        check(room_size > 2 * 0.6, "room_size", room_size, "> 1.2 (the agent and the boxes must fit)")
        check(0.0 <= porosity <= 1.0, "porosity", porosity, "in [0, 1]")
        check(int(time_limit) >= 1, "time_limit", time_limit, ">= 1")
        check(int(size) >= 16, "size", size, ">= 16")
        check(forward_step > 0, "forward_step", forward_step, "> 0")
        check(0.0 <= back_fraction <= 1.0, "back_fraction", back_fraction, "in [0, 1]")
        check(strafe_step >= 0, "strafe_step", strafe_step, ">= 0")
        check(turn_step >= 0, "turn_step", turn_step, ">= 0")
        check(int(blur) >= 1, "blur", blur, ">= 1")
        check(proximity_range >= 0, "proximity_range", proximity_range, ">= 0")
        check(render_mode in (None, "rgb_array"), "render_mode", render_mode, "None or 'rgb_array'")

        self.num_rows, self.num_cols = int(num_rows), int(num_cols)
        self.room_size = float(room_size)
        self.porosity = float(porosity)  # read at every reset, so it may be changed between episodes
        self.time_limit = int(time_limit)
        self.size = int(size)
        self.use_map = bool(use_map)
        self.forward_step = float(forward_step)
        self.back_fraction = float(back_fraction)
        self.strafe_step = float(strafe_step)
        self.turn_step = float(turn_step)
        self.baseline_reward = float(baseline_reward)
        self.blur = int(blur)
        self.proximity_range = float(proximity_range)
        self.proximity_offset = float(proximity_offset)
        self.proximity_mul = float(proximity_mul)
        self.goal_reward = float(goal_reward)
        self.final_goal_reward = float(final_goal_reward)
        self.reward_scale = float(reward_scale)
        self.render_mode = render_mode
        self._init_seed = seed
        self._seeded = False

        image = spaces.Box(0, 255, (self.size, self.size, 3), dtype=np.uint8)
        obs_spaces = {"image": image}
        if self.use_map:
            obs_spaces["map"] = spaces.Box(0, 255, (self.size, self.size, 3), dtype=np.uint8)
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)

        World = _world_class()
        try:
            self.world = World(self.size, self.room_size, self.forward_step)
        except Exception as exc:
            if "pyglet" in type(exc).__module__ or "GL" in type(exc).__name__ or "EGL" in str(exc):
                raise MazeRenderError(GL_HINT.format(cause=f"{type(exc).__name__}: {exc}")) from exc
            raise
        self._top_view_fbs: dict[int, Any] = {}
        self.layout: MazeLayout | None = None
        self._map_shape = (self.size, self.size)
        self._goal_margin = 1.1 * max(self.forward_step, self.strafe_step)
        self._marker_radius = max(1, self.size // 64)
        self._heading_length = max(3, self.size // 16)
        self._step_count = 0

    # ------------------------------------------------------------------ gymnasium API

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None and not self._seeded:
            seed = self._init_seed
        self._seeded = True
        super().reset(seed=seed)
        rng = self.np_random
        openings = layout_lib.generate_maze(rng, self.num_rows, self.num_cols, self.porosity)
        start, goals = layout_lib.sample_start_and_goals(rng, self.num_rows, self.num_cols, len(BOX_COLOURS))
        self.layout = MazeLayout(self.num_rows, self.num_cols, openings, start, goals)
        world = self.world
        world.plan = self.layout
        world._np_random = rng  # MiniWorld places the agent and the boxes with the env's generator
        image, _ = world.reset()
        self._extent = (world.min_x, world.max_x, world.min_z, world.max_z)
        self._boxes = list(world.boxes)
        self._found = [False] * len(self._boxes)
        self._visited = np.zeros(self._map_shape, dtype=bool)
        self._map_base = np.zeros(self._map_shape + (3,), dtype=np.uint8)
        self._cells_visited = np.zeros((self.num_rows, self.num_cols), dtype=bool)
        self._step_count = 0
        self._mark_visited()
        _, nearest = self._proximity()
        return self._observation(image, nearest), {}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (3,):
            raise ValueError(f"MazeExplorer expects an action of shape (3,), got {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"MazeExplorer got a non-finite action {action}")
        move, side, turn = (min(max(float(a), -1.0), 1.0) for a in action)
        world = self.world
        self._step_count += 1

        forward = move * self.forward_step * (1.0 if move >= 0 else self.back_fraction)
        strafe = side * self.strafe_step
        if forward or strafe:
            if not world.move_agent(forward, strafe) and forward and strafe:
                if not world.move_agent(forward, 0.0):  # slide along the wall
                    world.move_agent(0.0, strafe)
        if turn:
            world.turn_agent(-turn * self.turn_step)  # MiniWorld turns left for positive angles

        exploration = layout_lib.exploration_reward(self._mark_visited(), self.blur)
        goal = self._collect_goals()
        proximity, nearest = self._proximity()
        terms = {
            "baseline": self.baseline_reward,
            "exploration": exploration,
            "proximity": proximity,
            "goal": goal,
        }
        reward = layout_lib.total_reward(self.baseline_reward, exploration, proximity, goal, self.reward_scale)
        terminated = all(self._found)
        truncated = not terminated and self._step_count >= self.time_limit
        info = {"reward_terms": terms, "boxes_found": sum(self._found)}
        if terminated or truncated:
            info["episode_log"] = self.episode_log()
        obs = self._observation(world.render_obs(), nearest)
        return obs, reward, terminated, truncated, info

    def render(self):
        if self.render_mode == "rgb_array":
            return self.top_view(256)
        return None

    def close(self):
        if getattr(self, "world", None) is not None:
            self.world.release()
        super().close()

    # ------------------------------------------------------------------ extras

    def episode_log(self) -> dict[str, float]:
        """Scalars for the episode so far (``info["episode_log"]`` on the last step)."""
        return {
            "boxes_found": float(sum(self._found)),
            "visited_fraction": float(self._cells_visited.mean()),
            "map_coverage": float(self._visited.mean()),
            "success": float(all(self._found)),
        }

    def top_view(self, size: int = 256, render_agent: bool = True) -> np.ndarray:
        """MiniWorld's top-down view of the current maze (boxes, and the agent as a red triangle)."""
        world = self.world
        if size not in self._top_view_fbs:
            world.shadow_window.switch_to()
            with contextlib.redirect_stdout(io.StringIO()):
                self._top_view_fbs[size] = _load_miniworld()["FrameBuffer"](size, size, 4)
        return world.render_top_view(self._top_view_fbs[size], render_agent=render_agent)

    @property
    def agent(self):
        """MiniWorld's agent entity (``pos`` is ``[x, 0, z]``, ``dir`` radians, 0 facing +x)."""
        return self.world.agent

    @property
    def boxes(self) -> list:
        """The goal boxes not found yet (MiniWorld ``Box`` entities, red, green, blue order)."""
        return [box for box, found in zip(self._boxes, self._found) if not found]

    # ------------------------------------------------------------------ internals

    def _agent_map_coords(self) -> tuple[float, float]:
        pos = self.world.agent.pos
        return layout_lib.world_to_map(pos[0], pos[2], self._extent, self._map_shape)

    def _mark_visited(self) -> int:
        """Mark the blur square around the agent on the map; return the number of new map cells."""
        v, u = self._agent_map_coords()
        row, col = layout_lib.map_cell(v, u, self._map_shape)
        delta = layout_lib.mark_visited(self._visited, row, col, self.blur)
        if delta:
            r0, r1, c0, c1 = layout_lib.square_bounds(row, col, self.blur, self._map_shape)
            self._map_base[r0:r1, c0:c1] = layout_lib.VISITED_COLOUR
        pos = self.world.agent.pos
        pitch = self.room_size + GAP_SIZE
        cell_row = min(max(int(pos[2] // pitch), 0), self.num_rows - 1)
        cell_col = min(max(int(pos[0] // pitch), 0), self.num_cols - 1)
        self._cells_visited[cell_row, cell_col] = True
        return delta

    def _box_distance(self, box) -> float:
        agent = self.world.agent.pos
        return math.hypot(box.pos[0] - agent[0], box.pos[2] - agent[2])

    def _collect_goals(self) -> float:
        reward = 0.0
        agent_radius = self.world.agent.radius
        for i, box in enumerate(self._boxes):
            if self._found[i] or self._box_distance(box) >= agent_radius + box.radius + self._goal_margin:
                continue
            self._found[i] = True
            self.world.remove_box(box)
            reward += self.final_goal_reward if all(self._found) else self.goal_reward
        return reward

    def _proximity(self) -> tuple[float, tuple[int, float] | None]:
        """Summed proximity reward over unfound boxes, and (index, Delta) of the nearest in range."""
        total, nearest = 0.0, None
        agent_radius = self.world.agent.radius
        for i, box in enumerate(self._boxes):
            if self._found[i]:
                continue
            excess = float(
                layout_lib.proximity_excess(self._box_distance(box), agent_radius, box.radius, self.proximity_offset)
            )
            if 0.0 <= excess <= self.proximity_range:
                total += layout_lib.proximity_reward(excess, self.proximity_range, self.proximity_mul)
                if nearest is None or excess < nearest[1]:
                    nearest = (i, excess)
        return total, nearest

    def _observation(self, image: np.ndarray, nearest) -> dict[str, np.ndarray]:
        if nearest is not None:
            index, excess = nearest
            intensity = 1.0 - excess / self.proximity_range if self.proximity_range > 0 else 1.0
            layout_lib.draw_proximity_bars(image, BOX_COLOURS[index][1], intensity)
        obs = {"image": image}
        if self.use_map:
            v, u = self._agent_map_coords()
            obs["map"] = layout_lib.draw_agent(
                self._map_base.copy(), v, u, self.world.agent.dir, self._marker_radius, self._heading_length
            )
        return obs


if "MazeExplorer-v0" not in gym.registry:
    gym.register(id="MazeExplorer-v0", entry_point="envs.maze:MazeExplorer")
