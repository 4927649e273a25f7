"""Wrappers every suite shares: time limit, action repeat, action normalisation, one-hot discrete actions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class TimeLimit(gym.Wrapper):
    """Truncate an episode after ``duration`` steps of this wrapper (policy steps)."""

    def __init__(self, env: gym.Env, duration: int):
        super().__init__(env)
        if duration <= 0:
            raise ValueError(f"time_limit must be positive, got {duration}")
        self._duration = duration
        self._step = 0

    def reset(self, **kwargs):
        self._step = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._step += 1
        if self._step >= self._duration and not terminated:
            truncated = True
        return obs, reward, terminated, truncated, info


class ActionRepeat(gym.Wrapper):
    """Repeat each action ``repeat`` times, summing the rewards; stops early where the episode ends.

    For the ``gym_`` suite (DMC repeats inside its own env; Crafter and the maze use 1)."""

    def __init__(self, env: gym.Env, repeat: int):
        super().__init__(env)
        if repeat < 1:
            raise ValueError(f"action_repeat must be >= 1, got {repeat}")
        self._repeat = int(repeat)

    def step(self, action):
        total = 0.0
        for _ in range(self._repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            if terminated or truncated:
                break
        return obs, total, terminated, truncated, info


class NormalizeActions(gym.Wrapper):
    """Expose a ``Box`` action space as ``[-1, 1]`` on every finite dimension."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        space = env.action_space
        self._finite = np.isfinite(space.low) & np.isfinite(space.high)
        self._low = np.where(self._finite, space.low, -1.0)
        self._high = np.where(self._finite, space.high, 1.0)
        low = np.where(self._finite, -1.0, space.low).astype(np.float32)
        high = np.where(self._finite, 1.0, space.high).astype(np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        original = (action + 1.0) / 2.0 * (self._high - self._low) + self._low
        original = np.where(self._finite, original, action)
        return self.env.step(original)


class OneHotAction(gym.Wrapper):
    """A ``Discrete(n)`` env takes one-hot float vectors of length ``n``; other envs pass through.

    The agent's one-hot actor emits one-hot vectors, so every env looks continuous-shaped to it.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._discrete = isinstance(env.action_space, spaces.Discrete)
        if self._discrete:
            n = int(env.action_space.n)
            self.action_space = spaces.Box(0.0, 1.0, (n,), dtype=np.float32)
            self.action_space.discrete = True

    def step(self, action):
        if not self._discrete:
            return self.env.step(action)
        action = np.asarray(action)
        index = int(np.argmax(action))
        if action.shape != self.action_space.shape or not np.isclose(action[index], 1.0):
            raise ValueError(f"expected a one-hot action of shape {self.action_space.shape}, got {action}")
        return self.env.step(index)
