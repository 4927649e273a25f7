"""Any registered gymnasium env as a suite: ``gym_<id>`` or ``gym_<module>:<id>``.

Most gymnasium envs (classic control, Box2D, MuJoCo's gymnasium tasks, third-party packages) observe
one ``Box``; the agent reads a dict of named arrays. :class:`DictObservation` maps what gymnasium
registers onto that contract (``envs/__init__.py``):

* ``Box`` of ``uint8`` and shape ``(H, W, C)``, ``C`` in {1, 3} -> ``{"image": [size, C]}`` (resized
  when the env renders at another size);
* any other ``Box`` -> ``{"vector": flattened float32}``;
* ``Discrete(n)`` -> ``{"vector": one-hot float32 [n]}``;
* ``Dict`` of such spaces -> the same keys (images stay images, ``Discrete`` becomes one-hot, other
  Boxes float32 with their shape);
* anything else (Tuple, MultiDiscrete, MultiBinary, Text, Graph, ...) -> :class:`UnsupportedSpaceError`,
  one line naming the space and what is supported.

gymnasium's own wrappers stay on: an id registered with ``max_episode_steps`` (Pendulum-v1: 200,
CartPole-v1: 500) ends its episodes with ``truncated=True``, which the loop stores as a truncation
(``is_last`` without ``is_terminal``), not a termination.
"""

from __future__ import annotations

import difflib
import importlib
from typing import Sequence

import gymnasium
import numpy as np
from gymnasium import spaces

from envs import UnknownTaskError

# Keys the loop and the replay write next to the observations: an env may not use them.
RESERVED_KEYS = (
    "action",
    "reward",
    "is_first",
    "is_last",
    "is_terminal",
    "discount",
    "cont",
    "logprob",
    "plan_replan",
)  # the last: visualize.REPLAN_KEY, stored per step by planning runs
SUPPORTED = "Box, Discrete, or a Dict of them"


class UnsupportedSpaceError(UnknownTaskError):
    """The env's observation or action space is not one this library can read or drive."""


def is_image(space: spaces.Space) -> bool:
    return (
        isinstance(space, spaces.Box)
        and space.dtype == np.uint8
        and len(space.shape) == 3
        and space.shape[-1] in (1, 3)
    )


def _resize(image: np.ndarray, size: Sequence[int]) -> np.ndarray:
    if image.shape[:2] == tuple(size):
        return image
    from PIL import Image

    height, width = size
    channels = image.shape[-1]
    resized = Image.fromarray(image[..., 0] if channels == 1 else image).resize((width, height), Image.BILINEAR)
    return np.array(resized, dtype=np.uint8).reshape(height, width, channels)  # a writable copy


class DictObservation(gymnasium.ObservationWrapper):
    """An env's observations as a dict of ``uint8`` images ``[H, W, C]`` and ``float32`` vectors."""

    def __init__(self, env: gymnasium.Env, size: Sequence[int], task: str):
        super().__init__(env)
        self._size = tuple(int(s) for s in size)
        space = env.observation_space
        self._is_dict = isinstance(space, spaces.Dict)
        if self._is_dict:
            named = dict(space.spaces)
            clash = sorted(set(named) & set(RESERVED_KEYS))
            if clash:
                raise UnsupportedSpaceError(
                    f"task '{task}': observation keys {clash} clash with the keys the replay writes "
                    f"({', '.join(RESERVED_KEYS)}); rename them in the env (or wrap it)"
                )
        else:
            named = {"image" if is_image(space) else "vector": space}
        self._converters, converted = {}, {}
        for key, sub in named.items():
            where = f"observation '{key}'" if self._is_dict else "observation space"
            self._converters[key], converted[key] = self._converter(sub, f"task '{task}': the {where}")
        self.observation_space = spaces.Dict(converted)

    def _converter(self, space: spaces.Space, what: str):
        """``space`` -> ``(function raw value -> array, the array's Box)``."""
        # In a Dict, any uint8 [H, W, C] is an image (the maze's map has more than 3 channels).
        if (
            is_image(space)
            or self._is_dict
            and isinstance(space, spaces.Box)
            and space.dtype == np.uint8
            and len(space.shape) == 3
        ):
            resize = space.shape[-1] in (1, 3)
            shape = (*self._size, space.shape[-1]) if resize else space.shape
            convert = (lambda x: _resize(np.asarray(x, np.uint8), self._size)) if resize else np.asarray
            return convert, spaces.Box(0, 255, shape, np.uint8)
        if isinstance(space, spaces.Discrete):
            eye, start = np.eye(int(space.n), dtype=np.float32), int(space.start)
            return (lambda x: eye[int(x) - start]), spaces.Box(0.0, 1.0, (int(space.n),), np.float32)
        if isinstance(space, spaces.Box):
            # Vectors are 0-d or 1-d (the encoder's MLP reads those); anything wider is flattened.
            shape = space.shape if len(space.shape) <= 1 else (int(np.prod(space.shape)),)
            low, high = (np.asarray(bound, np.float32).reshape(shape) for bound in (space.low, space.high))
            return (lambda x: np.asarray(x, np.float32).reshape(shape)), spaces.Box(low, high, shape, np.float32)
        raise UnsupportedSpaceError(
            f"{what} is {type(space).__name__} ({space}); supported: {SUPPORTED} (wrap the env in a "
            f"gymnasium.ObservationWrapper that returns one of these)"
        )

    def observation(self, observation):
        if not self._is_dict:
            ((key, convert),) = self._converters.items()
            return {key: convert(observation)}
        return {key: convert(observation[key]) for key, convert in self._converters.items()}


def _import_module(module: str, task: str) -> None:
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as error:
        raise UnknownTaskError(
            f"task '{task}': cannot import module '{module}' ({error}); install it, or check "
            f"the name before ':' (gym_<module>:<id>)"
        ) from error


def make(name: str, size: Sequence[int], task: str, render_mode: str | None = None) -> gymnasium.Env:
    """``name`` is ``<id>`` or ``<module>:<id>`` -> the env with dict observations (gymnasium's own
    TimeLimit kept). Unknown ids and unsupported spaces raise :class:`UnknownTaskError` (one line).
    ``render_mode`` goes to ``gymnasium.make`` (``"rgb_array"``: ``env.render()`` returns the frame,
    for videos of tasks that observe no image)."""
    module, _, env_id = name.rpartition(":")
    if module:
        _import_module(module, task)
    if env_id not in gymnasium.registry:
        close = difflib.get_close_matches(env_id, list(gymnasium.registry), n=3)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise UnknownTaskError(
            f"task '{task}': gymnasium has no env '{env_id}' registered (gym_<id>, or gym_<module>:<id> to import "
            f"the module that registers it first).{hint}"
        )
    try:
        env = gymnasium.make(env_id, disable_env_checker=True, **({"render_mode": render_mode} if render_mode else {}))
    except gymnasium.error.Error as error:
        raise UnknownTaskError(f"task '{task}': gymnasium cannot make '{env_id}': {error}") from error
    action = env.action_space
    if (
        not isinstance(action, (spaces.Box, spaces.Discrete))
        or isinstance(action, spaces.Box)
        and len(action.shape) != 1
    ):
        env.close()
        raise UnsupportedSpaceError(
            f"task '{task}': the action space is {type(action).__name__} ({action}); supported: a 1-d Box or "
            f"Discrete (wrap the env in a gymnasium.ActionWrapper that takes one of these)"
        )
    try:
        return DictObservation(env, size, task)
    except UnsupportedSpaceError:
        env.close()
        raise
