"""Exploration behaviours: which action the agent takes while collecting training data.

Each behaviour maps a posterior feature ``[B, F]`` to an action ``[B, A]``.
"""

from __future__ import annotations

import torch
from gymnasium import spaces

import models


class Greedy:
    """Sample the task actor (DreamerV3's default: its entropy bonus does the exploring)."""

    def __init__(self, behavior: models.ImagBehavior):
        self._behavior = behavior

    def act(self, feat: torch.Tensor) -> torch.Tensor:
        return self._behavior.actor(feat).sample()


class Random:
    """Uniform actions: uniform in [-1, 1] for boxes, a uniform one-hot for discrete actions."""

    def __init__(self, action_space: spaces.Box):
        self._discrete = bool(getattr(action_space, "discrete", False))
        self._dim = int(action_space.shape[0])

    def act(self, feat: torch.Tensor) -> torch.Tensor:
        batch = feat.shape[0]
        if self._discrete:
            index = torch.randint(0, self._dim, (batch,), device=feat.device)
            return torch.nn.functional.one_hot(index, self._dim).float()
        return torch.rand(batch, self._dim, device=feat.device) * 2.0 - 1.0


BEHAVIORS = ("greedy", "random")


def make(name: str, action_space: spaces.Box, behavior: models.ImagBehavior):
    if name == "greedy":
        return Greedy(behavior)
    if name == "random":
        return Random(action_space)
    raise ValueError(f"expl_behavior must be one of {', '.join(BEHAVIORS)}, got '{name}'")
