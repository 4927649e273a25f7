"""Environment suites behind one factory.

The contract every suite module follows (``dmc.py``, ``crafter.py``, ``maze.py``):

* a ``gymnasium.Env`` with ``observation_space`` a ``spaces.Dict`` of ``Box`` spaces (images are
  ``uint8`` arrays ``[H, W, C]``; vectors are ``float32``), and ``action_space`` a ``Box`` in
  ``[-1, 1]`` or a ``Discrete``;
* ``reset(seed=None, options=None) -> (obs, info)`` and
  ``step(action) -> (obs, reward, terminated, truncated, info)`` (gymnasium >= 1.0);
* the observation dict holds observations only; the loop adds ``is_first``/``is_last``/
  ``is_terminal`` itself;
* on the last step of an episode ``info["episode_log"]`` may hold ``{name: float}`` scalars that the
  loop logs with the episode (Crafter's achievements, for example);
* optional ``state_dict()``/``load_state_dict(d)`` for state that must survive a resume (for
  example Crafter's achievement tally across episodes).

``make_env(task, env_config, seed)`` turns ``suite_task`` (``dmc_walker_walk``, ``crafter_reward``,
``maze``, ``gym_Pendulum-v1``, ``gym_<module>:<id>``, ``bsuite_deep_sea/4``, ``bsuite_deep_sea_10``) into such an env, wrapped with the shared wrappers (time limit, one-hot discrete
actions).
"""

from __future__ import annotations

import difflib
from typing import Any, Mapping

from gymnasium import spaces

from envs import wrappers

SUITES = ("dmc", "crafter", "maze", "gym", "bsuite")


class UnknownTaskError(ValueError):
    """The task name does not name a known suite or task."""


def split_task(task: str) -> tuple[str, str]:
    """``'dmc_walker_walk' -> ('dmc', 'walker_walk')``; ``'maze' -> ('maze', '')``."""
    suite, _, name = task.partition("_")
    if suite not in SUITES:
        close = difflib.get_close_matches(suite, SUITES, n=3)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise UnknownTaskError(
            f"unknown suite '{suite}' in task '{task}': tasks are named suite_task with suite one of "
            f"{', '.join(SUITES)} (e.g. dmc_walker_walk, crafter_reward, maze).{hint}"
        )
    return suite, name


def make_env(task: str, env_config: Mapping[str, Any], seed: int):
    """Build the env for ``task`` with the wrappers every suite shares.

    ``env_config`` holds the keys of the resolved config that environments read: ``size``,
    ``action_repeat``, ``time_limit`` (policy steps, already divided by ``action_repeat``),
    ``camera``, ``render_fast``, ``mlp_keys``/``proprio``, ``render_image`` (DMC: False leaves out the
    ``image`` observation and its rendering, for runs where no network reads pixels), ``render_mode``
    (gym: gymnasium's, ``"rgb_array"`` for ``env.render()`` frames) and the suite's own block
    (``crafter``, ``maze``).
    """
    suite, name = split_task(task)
    if suite == "dmc":
        from envs import dmc

        env = dmc.DeepMindControl(
            name,
            action_repeat=env_config["action_repeat"],
            size=tuple(env_config["size"]),
            camera=env_config.get("camera"),
            proprio=env_config.get("proprio", False),
            render_fast=env_config.get("render_fast", False),
            render=env_config.get("render_image", True),
            seed=seed,
        )
    elif suite == "crafter":
        from envs import crafter

        env = crafter.Crafter(
            name,
            size=tuple(env_config["size"]),
            seed=seed,
            length=env_config.get("time_limit"),
            **env_config.get("crafter", {}),
        )
    elif suite == "gym":
        # Any registered gymnasium id, e.g. gym_Pendulum-v1 or gym_tests.synthetic:PushRight-v0.
        from envs import gym_suite

        env = gym_suite.make(name, env_config["size"], task, render_mode=env_config.get("render_mode"))
        if env_config["action_repeat"] > 1:
            env = wrappers.ActionRepeat(env, int(env_config["action_repeat"]))
    elif suite == "bsuite":
        # bsuite_deep_sea/4 (bsuite's ids) or bsuite_deep_sea_10 (a size); bsuite's own CSV log with csv_dir
        from envs import bsuite_suite

        env = bsuite_suite.BSuite(name, seed=seed, csv_dir=env_config.get("bsuite_csv_dir"))
    elif suite == "maze":
        from envs import maze

        if name:
            raise UnknownTaskError(
                f"unknown task '{task}': the maze suite has one task, 'maze' (set maze.porosity etc.)"
            )
        height, width = env_config["size"]
        if height != width:
            raise ValueError(f"the maze renders square images; got size {env_config['size']}")
        # One limit: the env ends its own episode (with its episode_log) exactly where TimeLimit would.
        limit = env_config.get("time_limit") or 4096
        env = maze.MazeExplorer(seed=seed, size=height, time_limit=limit, **env_config.get("maze", {}))
    else:  # pragma: no cover - split_task guards this
        raise UnknownTaskError(task)
    if isinstance(env.action_space, spaces.Box):
        env = wrappers.NormalizeActions(env)
    env = wrappers.OneHotAction(env)
    if env_config.get("time_limit"):
        env = wrappers.TimeLimit(env, int(env_config["time_limit"]))
    return env
