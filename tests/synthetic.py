"""Tiny synthetic environments for the tests (registered gymnasium ids: PushRight-v0 and its faulty
variants, TinyCamera-v0, an image-observation env with Discrete actions).

PushRight: the agent sits at x in [-1, 1], starts at 0 and moves by ``0.1 * action``; the reward of a step
is the position it reaches. A random policy random-walks around 0 (mean return 0); pushing right
for the whole 50-step episode earns about 45.
"""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class PushRight(gym.Env):
    def __init__(self, length: int = 50):
        self.observation_space = spaces.Dict({"position": spaces.Box(-1.0, 1.0, (1,), np.float32)})
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._length, self._x, self._t = length, 0.0, 0

    def _obs(self):
        return {"position": np.array([self._x], np.float32)}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self._x, self._t = 0.0, 0
        return self._obs(), {}

    def step(self, action):
        self._x = float(np.clip(self._x + 0.1 * float(np.clip(action[0], -1, 1)), -1.0, 1.0))
        self._t += 1
        return self._obs(), self._x, False, self._t >= self._length, {}


gym.register("PushRight-v0", entry_point=PushRight)


class FlakyPushRight(PushRight):
    """PushRight whose ``step`` raises once, at the 30th step of its second episode (a simulated
    physics error); a rebuilt instance does not raise again (class-level flag)."""

    raised = False

    def reset(self, seed=None, options=None):
        self._episodes = getattr(self, "_episodes", 0) + 1
        return super().reset(seed=seed, options=options)

    def step(self, action):
        if self._episodes == 2 and self._t == 29 and not FlakyPushRight.raised:
            FlakyPushRight.raised = True
            raise RuntimeError("simulated PhysicsError")
        return super().step(action)


class BrokenReset(PushRight):
    """An env that fails on every reset."""

    def reset(self, seed=None, options=None):
        raise RuntimeError("simulated GL error on reset")


class TinyCamera(gym.Env):
    """Observes a uint8 10x12x3 frame (grey, its left half green, its red channel 40 x the step count)
    as a single Box; the reward is the action (Discrete(2)); 5 steps an episode, truncated."""

    def __init__(self):
        self.observation_space = spaces.Box(0, 255, (10, 12, 3), np.uint8)
        self.action_space = spaces.Discrete(2)
        self._t = 0

    def _frame(self):
        frame = np.full((10, 12, 3), 40, np.uint8)
        frame[:, :6, 1] = 200  # left half green: survives resizing as a left-right split
        frame[..., 0] = 40 * self._t  # the frames of an episode differ
        return frame

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._frame(), {}

    def step(self, action):
        self._t += 1
        return self._frame(), float(action), False, self._t >= 5, {}


gym.register("TinyCamera-v0", entry_point=TinyCamera)
gym.register("FlakyPushRight-v0", entry_point=FlakyPushRight)
gym.register("BrokenReset-v0", entry_point=BrokenReset)
