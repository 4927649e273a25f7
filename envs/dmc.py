"""DeepMind Control Suite from pixels.

Observations: ``image`` uint8 ``[H, W, 3]`` rendered from ``camera`` (0, or 2 for quadruped),
plus with ``proprio=True`` every proprioceptive key as a float32 vector. The action space is the
task's own bounds; the factory wraps it in ``NormalizeActions`` so the agent acts in ``[-1, 1]``. One env step repeats the action ``action_repeat``
frames and sums their rewards. dm_control's own 1000-frame limit ends an episode as truncation;
a zero discount (none of the six paper tasks) as termination.
"""

from __future__ import annotations

import difflib

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs import gl

# Names that differ between the task string and dm_control's domain name.
DOMAIN_ALIASES = {"cup": "ball_in_cup", "pointmass": "point_mass"}


class DeepMindControl(gym.Env):
    metadata = {"render_modes": []}

    def __init__(
        self,
        name: str,
        action_repeat: int = 2,
        size=(64, 64),
        camera: int | None = None,
        proprio: bool = False,
        render_fast: bool = False,
        render: bool = True,
        seed: int | None = None,
    ):
        gl.choose_mujoco_gl()
        from dm_control import suite

        domain, task = self._split(name, suite)
        self._env = suite.load(domain, task, task_kwargs={"random": seed})
        self._action_repeat = int(action_repeat)
        if self._action_repeat < 1:
            raise ValueError(f"action_repeat must be >= 1, got {action_repeat}")
        self._size = tuple(size)
        self._camera = camera if camera is not None else (2 if domain == "quadruped" else 0)
        self._proprio = proprio
        # Without a network that reads pixels (dmc_proprio), rendering is the step's whole cost: ~62 ms
        # of software GL against ~1 ms of physics for walker at 64x64 on one core, so it is skipped.
        self._render = render
        if not (render or proprio):
            raise ValueError("DeepMindControl needs render=True or proprio=True: it would observe nothing")
        if render_fast:
            # Shadows and multisampling dominate the cost of a 64x64 frame on software GL.
            self._env.physics.model.vis.quality.shadowsize = 0
            self._env.physics.model.vis.quality.offsamples = 0
            self._env.physics.model.light_castshadow[:] = 0
        spec = self._env.action_spec()
        # The task's own bounds; the factory's NormalizeActions exposes them as [-1, 1].
        self.action_space = spaces.Box(
            spec.minimum.astype(np.float32), spec.maximum.astype(np.float32), spec.shape, dtype=np.float32
        )
        obs_spaces = {"image": spaces.Box(0, 255, (*self._size, 3), dtype=np.uint8)} if render else {}
        if proprio:
            for key, value in self._env.observation_spec().items():
                obs_spaces[key] = spaces.Box(-np.inf, np.inf, (int(np.prod(value.shape)) or 1,), dtype=np.float32)
        self.observation_space = spaces.Dict(obs_spaces)

    @staticmethod
    def _split(name: str, suite) -> tuple[str, str]:
        valid = [f"{d}_{t}" for d, t in suite.ALL_TASKS]
        for alias, domain in DOMAIN_ALIASES.items():
            if name.startswith(alias + "_"):
                name = domain + name[len(alias) :]
        for domain, task in suite.ALL_TASKS:
            if name == f"{domain}_{task}":
                return domain, task
        from envs import UnknownTaskError

        close = difflib.get_close_matches(name, valid, n=3)
        raise UnknownTaskError(
            f"unknown DMC task 'dmc_{name}'; closest: {', '.join('dmc_' + c for c in close) or 'none'}"
            f" (all: dm_control.suite.ALL_TASKS)"
        )

    def _obs(self, time_step) -> dict[str, np.ndarray]:
        obs = {"image": self.render_frame()} if self._render else {}
        if self._proprio:
            for key, value in time_step.observation.items():
                obs[key] = np.asarray(value, np.float32).reshape(-1)
        return obs

    def render_frame(self) -> np.ndarray:
        try:
            return np.ascontiguousarray(self._env.physics.render(*self._size, camera_id=self._camera))
        except Exception as error:
            raise gl.HeadlessGLError(
                f"MuJoCo could not render ({type(error).__name__}: {error}); {gl.INSTALL_HINT}"
            ) from error

    def reset(self, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._env.task.random.seed(seed)
        time_step = self._env.reset()
        return self._obs(time_step), {}

    def step(self, action):
        action = np.clip(np.asarray(action, np.float64), self.action_space.low, self.action_space.high)
        reward = 0.0
        for _ in range(self._action_repeat):
            time_step = self._env.step(action)
            reward += time_step.reward or 0.0
            if time_step.last():
                break
        terminated = bool(time_step.last() and time_step.discount == 0)
        truncated = bool(time_step.last() and not terminated)
        return self._obs(time_step), float(reward), terminated, truncated, {}
