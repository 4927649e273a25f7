"""Crafter (Hafner, 2021) as a gymnasium env, deterministic per seed, with the benchmark score.

Tasks: ``reward`` (Crafter's own reward: +1 for each achievement unlocked for the first time in the
episode, +-0.1 per health point gained or lost) and ``noreward`` (reward always 0; achievements
are still tracked and logged).

Spaces:

* observation: ``{"image": uint8 [H, W, 3]}`` with ``(H, W) = size`` (64 x 64 by default);
* action: ``Discrete(17)`` (the factory wraps it as one-hot vectors).

Episodes end by death (``terminated``) or after ``length`` steps (``truncated``). On the last
step ``info["episode_log"]`` holds floats:

* ``log_achievement_<name>``: how often each of the 22 achievements was unlocked this episode;
* ``success_rate_<name>``: percentage of all episodes this env instance has finished (this one
  included) in which the achievement was unlocked at least once;
* ``crafter_score``: the benchmark score of those success rates,
  ``exp(mean_i ln(1 + s_i)) - 1`` (in percent, 0..100).

The tally behind the last two survives a resume through ``state_dict()``/``load_state_dict()``.
Only episodes that this env ends itself are counted: an outer ``TimeLimit`` shorter than
``length`` cuts episodes the tally never sees, so keep ``length <= time_limit``.

Determinism: Crafter keeps the creatures of each world chunk in a ``set``, which iterates in
memory-address order; its balancing step despawns ``creatures[random index]`` from that order,
so the same seed gave different worlds in different processes. We swap the container for one
that iterates in insertion order (see ``_InsertionOrderWorld``) without changing anything else.

Speed: world generation calls OpenSimplex noise per cell; with ``numba`` installed, ``opensimplex``
compiles it and resets get ~15x faster (1.9 s -> 0.12 s on a 2-core CPU). numba is optional.
"""

from __future__ import annotations

import collections
import functools
from typing import Any, Iterable, Iterator, Mapping

import gymnasium as gym
import numpy as np
from gymnasium import spaces

TASKS = ("reward", "noreward")

# Crafter 1.8's 22 achievements, listed here so the score functions need no crafter install; the
# env checks at construction that the installed crafter has exactly these.
ACHIEVEMENTS = (
    "collect_coal",
    "collect_diamond",
    "collect_drink",
    "collect_iron",
    "collect_sapling",
    "collect_stone",
    "collect_wood",
    "defeat_skeleton",
    "defeat_zombie",
    "eat_cow",
    "eat_plant",
    "make_iron_pickaxe",
    "make_iron_sword",
    "make_stone_pickaxe",
    "make_stone_sword",
    "make_wood_pickaxe",
    "make_wood_sword",
    "place_furnace",
    "place_plant",
    "place_stone",
    "place_table",
    "wake_up",
)

_SEED_MODULUS = 2**31 - 1  # crafter seeds numpy's RandomState with values below this


# ----------------------------------------------------------------------------- score math


def unlocked_tally(episode_achievement_counts: Iterable[Mapping[str, int]]) -> tuple[int, dict[str, int]]:
    """Number of episodes and, per achievement, the number of episodes that unlocked it at least once."""
    episodes = 0
    unlocked = dict.fromkeys(ACHIEVEMENTS, 0)
    for counts in episode_achievement_counts:
        unknown = set(counts) - set(ACHIEVEMENTS)
        if unknown:
            raise ValueError(f"unknown achievements {sorted(unknown)}; valid: {', '.join(ACHIEVEMENTS)}")
        episodes += 1
        for name in ACHIEVEMENTS:
            unlocked[name] += int(counts.get(name, 0) > 0)
    return episodes, unlocked


def rates_from_tally(episodes: int, unlocked: Mapping[str, int]) -> dict[str, float]:
    """Success rate in percent of each achievement from ``unlocked_tally``'s output."""
    if episodes <= 0:
        raise ValueError("success rates need at least one finished episode")
    return {name: 100.0 * unlocked.get(name, 0) / episodes for name in ACHIEVEMENTS}


def success_rates(episode_achievement_counts: list[dict[str, int]]) -> dict[str, float]:
    """Percentage of episodes in which each of the 22 achievements was unlocked at least once.

    Each list entry maps achievement name -> count in one episode; missing names count as 0.
    """
    return rates_from_tally(*unlocked_tally(episode_achievement_counts))


def crafter_score(success_rates: Mapping[str, float]) -> float:
    """Crafter's benchmark score: ``exp(mean_i ln(1 + s_i)) - 1`` over success rates ``s_i`` in percent.

    The log rewards rare achievements: lifting one from 0 to 1 % counts as much as 1 to 3 %.
    """
    if not success_rates:
        raise ValueError("crafter_score needs at least one success rate")
    rates = np.asarray(list(success_rates.values()), dtype=np.float64)
    if np.any(rates < 0) or np.any(rates > 100):
        raise ValueError(f"success rates must be percentages in [0, 100], got {dict(success_rates)}")
    return float(np.exp(np.mean(np.log1p(rates))) - 1.0)


# ----------------------------------------------------------------------------- determinism


class _InsertionOrderedSet:
    """The part of ``set`` that crafter's World uses (add, remove, iterate), iterating in insertion order."""

    __slots__ = ("_items",)

    def __init__(self) -> None:
        self._items: dict[Any, None] = {}  # dicts keep insertion order; values unused

    def add(self, item: Any) -> None:
        self._items[item] = None

    def remove(self, item: Any) -> None:
        del self._items[item]  # KeyError on a missing item, like set.remove

    def discard(self, item: Any) -> None:
        self._items.pop(item, None)

    def __contains__(self, item: Any) -> bool:
        return item in self._items

    def __iter__(self) -> Iterator[Any]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)


@functools.cache
def _insertion_order_world(base: type) -> type:
    """A subclass of crafter's ``engine.World`` whose per-chunk object containers keep insertion order.

    Objects enter a chunk in the order of the (index-ordered) object updates, so that order is a
    pure function of the seed and the actions, unlike the memory order of crafter's ``set``.
    """

    class _InsertionOrderWorld(base):  # type: ignore[misc, valid-type]
        def reset(self, seed=None):
            super().reset(seed)
            self._chunks = collections.defaultdict(_InsertionOrderedSet)

    return _InsertionOrderWorld


def _import_crafter():
    try:
        import crafter
    except ImportError as error:
        raise ImportError(
            "the Crafter suite needs the crafter package: pip install crafter "
            "(add numba for ~15x faster resets: pip install crafter numba)"
        ) from error
    return crafter


# ----------------------------------------------------------------------------- env


class Crafter(gym.Env):
    """Crafter with a gymnasium >= 1.0 API, insertion-ordered world objects and the achievement tally.

    ``size`` is the observation ``(height, width)``; ``area`` (world cells) and ``view`` (visible
    grid cells, the bottom rows show the inventory) are crafter's own ``(x, y)`` arguments;
    ``length`` is crafter's episode length in steps (its end is a truncation; 0 or None: no end).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        task: str,
        size: tuple[int, int] = (64, 64),
        seed: int | None = None,
        area: tuple[int, int] = (64, 64),
        view: tuple[int, int] = (9, 9),
        length: int | None = 10000,
    ):
        if task not in TASKS:
            from envs import UnknownTaskError

            raise UnknownTaskError(
                f"unknown Crafter task '{task}': valid tasks are {', '.join(TASKS)} (e.g. crafter_reward)"
            )
        crafter = _import_crafter()
        if tuple(crafter.constants.achievements) != ACHIEVEMENTS:
            raise ImportError(
                f"crafter {getattr(crafter, '__version__', '?')} has achievements "
                f"{crafter.constants.achievements}, this module expects crafter 1.8's: pip install crafter==1.8.3"
            )
        height, width = (int(s) for s in size)
        if seed is None:
            seed = int(np.random.SeedSequence().entropy % _SEED_MODULUS)
        # crafter renders a (size[0], size[1]) canvas and transposes it, so its size is (width, height).
        self._env = crafter.Env(
            area=tuple(area),
            view=tuple(view),
            size=(width, height),
            reward=task == "reward",
            length=length or 0,
            seed=int(seed) % _SEED_MODULUS,
        )
        world = self._env._world
        world.__class__ = _insertion_order_world(type(world))  # only reset() differs
        world.reset()
        self.observation_space = spaces.Dict({"image": spaces.Box(0, 255, (height, width, 3), np.uint8)})
        self.action_space = spaces.Discrete(len(crafter.constants.actions))
        self._done = True  # step() needs a reset() first
        self._episodes = 0  # episodes finished by this env (death or length)
        self._unlocked = dict.fromkeys(ACHIEVEMENTS, 0)  # finished episodes that unlocked each achievement

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            # Restart crafter's world sequence: episode k gets world seed hash((seed, k)), and an
            # int tuple's hash is the same in every process (only str/bytes hashes are salted).
            self._env._seed = int(seed) % _SEED_MODULUS
            self._env._episode = 0
        image = self._env.reset()
        self._done = False
        return {"image": image}, {}

    def step(self, action):
        if self._done:
            raise RuntimeError("Crafter.step() called before reset() or after the episode ended")
        action = int(action)
        if not 0 <= action < self.action_space.n:
            raise ValueError(f"Crafter action must be in [0, {self.action_space.n}), got {action}")
        image, reward, done, info = self._env.step(action)
        terminated = info["discount"] == 0.0  # crafter's discount is 0 exactly when the player died
        truncated = bool(done) and not terminated
        self._done = bool(done)
        info["player_pos"] = info["player_pos"].copy()  # crafter hands out the player's live array
        if done:
            info["episode_log"] = self._finish_episode(info["achievements"])
        return {"image": image}, float(reward), terminated, truncated, info

    def _finish_episode(self, achievements: Mapping[str, int]) -> dict[str, float]:
        self._episodes += 1
        for name in ACHIEVEMENTS:
            self._unlocked[name] += int(achievements[name] > 0)
        rates = rates_from_tally(self._episodes, self._unlocked)
        log = {f"log_achievement_{name}": float(achievements[name]) for name in ACHIEVEMENTS}
        log.update({f"success_rate_{name}": rate for name, rate in rates.items()})
        log["crafter_score"] = crafter_score(rates)
        return log

    def state_dict(self) -> dict[str, Any]:
        """The achievement tally and the world counter, so a resumed run continues both."""
        return {
            "episodes": self._episodes,
            "unlocked": dict(self._unlocked),
            "world_episode": int(self._env._episode),  # resets so far: the next world is world_episode + 1
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        unlocked = dict(state["unlocked"])
        if set(unlocked) != set(ACHIEVEMENTS):
            raise ValueError(f"Crafter state has achievements {sorted(unlocked)}, expected {list(ACHIEVEMENTS)}")
        episodes = int(state["episodes"])
        if episodes < 0 or any(not 0 <= int(n) <= episodes for n in unlocked.values()):
            raise ValueError(f"inconsistent Crafter tally: {episodes} episodes, unlocked {unlocked}")
        self._episodes = episodes
        self._unlocked = {name: int(unlocked[name]) for name in ACHIEVEMENTS}
        self._env._episode = int(state.get("world_episode", self._env._episode))


__all__ = ["ACHIEVEMENTS", "TASKS", "Crafter", "crafter_score", "rates_from_tally", "success_rates", "unlocked_tally"]
