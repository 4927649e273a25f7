"""Tests for envs/crafter.py: score math on hand-made data, the env contract, the tally, determinism."""

from __future__ import annotations

import json
import math
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from envs import crafter as crafter_env
from envs.crafter import ACHIEVEMENTS, Crafter, crafter_score, success_rates

REPO = pathlib.Path(__file__).resolve().parents[1]
NOOP = 0


def small_env(task: str = "reward", **kwargs) -> Crafter:
    """A 32 x 32 world: resets are ~4x faster than the default 64 x 64 (world generation is per cell)."""
    return Crafter(task, **{"seed": 0, "area": (32, 32), "length": 20, **kwargs})


def run_episode(env: Crafter, action: int = NOOP) -> tuple[list[float], dict]:
    """Step ``env`` (already reset) with one action until the episode ends; rewards and last info."""
    rewards = []
    while True:
        _, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        if terminated or truncated:
            return rewards, info


# ----------------------------------------------------------------------------- score math


def test_crafter_score_hand_computed():
    assert crafter_score(dict.fromkeys(ACHIEVEMENTS, 0.0)) == pytest.approx(0.0, abs=1e-12)
    assert crafter_score(dict.fromkeys(ACHIEVEMENTS, 100.0)) == pytest.approx(100.0)
    one = dict.fromkeys(ACHIEVEMENTS, 0.0) | {"collect_wood": 100.0}
    assert crafter_score(one) == pytest.approx(math.exp(math.log(101) / 22) - 1)
    # Two achievements at 50 % and 10 %: geometric mean of (1 + s) over 22 entries, minus one.
    two = dict.fromkeys(ACHIEVEMENTS, 0.0) | {"collect_wood": 50.0, "wake_up": 10.0}
    assert crafter_score(two) == pytest.approx(math.exp((math.log(51) + math.log(11)) / 22) - 1)


def test_crafter_score_rejects_bad_rates():
    with pytest.raises(ValueError):
        crafter_score({})
    with pytest.raises(ValueError, match="percentages"):
        crafter_score({"collect_wood": 0.5, "wake_up": 101.0})


def test_success_rates_hand_made():
    episodes = [
        {"collect_wood": 3, "wake_up": 1},
        {"collect_wood": 1},
        {"collect_wood": 0, "place_table": 2},
        {},
    ]
    rates = success_rates(episodes)
    assert set(rates) == set(ACHIEVEMENTS)
    assert rates["collect_wood"] == pytest.approx(50.0)  # unlocked in 2 of 4 episodes, counts don't matter
    assert rates["wake_up"] == pytest.approx(25.0)
    assert rates["place_table"] == pytest.approx(25.0)
    assert all(rates[name] == 0.0 for name in ACHIEVEMENTS if name not in ("collect_wood", "wake_up", "place_table"))


def test_success_rates_rejects_unknown_names_and_empty():
    with pytest.raises(ValueError, match="collect_wod"):
        success_rates([{"collect_wod": 1}])
    with pytest.raises(ValueError):
        success_rates([])


# ----------------------------------------------------------------------------- env contract


def test_unknown_task_names_valid_tasks():
    with pytest.raises(ValueError, match="reward, noreward"):
        Crafter("rewards")


def test_missing_crafter_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "crafter", None)  # makes `import crafter` raise ImportError
    with pytest.raises(ImportError, match="pip install crafter"):
        Crafter("reward")


def test_spaces_and_observation():
    env = small_env(size=(64, 64))
    assert env.action_space.n == 17
    assert env.observation_space["image"].shape == (64, 64, 3)
    assert env.observation_space["image"].dtype == np.uint8
    obs, info = env.reset()
    assert set(obs) == {"image"} and isinstance(info, dict)
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert isinstance(reward, float) and terminated is False and truncated is False


def test_non_square_size_is_height_width():
    env = small_env(size=(48, 80))
    obs, _ = env.reset()
    assert obs["image"].shape == (48, 80, 3) == env.observation_space["image"].shape


def test_noreward_is_zero_while_reward_task_is_not():
    rewards = {}
    for task in ("reward", "noreward"):
        env = small_env(task)
        env.reset()
        env._env._player.health -= 3  # a lost health point is -0.1 reward in the reward task
        _, rewards[task], _, _, info = env.step(NOOP)
        assert info["reward"] == pytest.approx(rewards["reward"])  # crafter's own reward, either task
    assert rewards["reward"] < 0
    assert rewards["noreward"] == 0.0


def test_episode_log_at_end_of_episode():
    env = small_env("noreward")
    # One earlier episode that collected wood and woke up, then a noop episode that unlocks nothing.
    env.load_state_dict({"episodes": 1, "unlocked": dict.fromkeys(ACHIEVEMENTS, 0) | {"collect_wood": 1, "wake_up": 1}})
    env.reset()
    rewards, info = run_episode(env)
    assert len(rewards) == 20 and all(r == 0.0 for r in rewards)
    assert not any(info["achievements"].values())
    log = info["episode_log"]
    assert {f"log_achievement_{name}" for name in ACHIEVEMENTS} <= set(log)
    assert {f"success_rate_{name}" for name in ACHIEVEMENTS} <= set(log)
    assert len(log) == 2 * 22 + 1 and all(isinstance(v, float) for v in log.values())
    assert all(log[f"log_achievement_{name}"] == 0.0 for name in ACHIEVEMENTS)  # this episode's counts
    assert log["success_rate_collect_wood"] == log["success_rate_wake_up"] == pytest.approx(50.0)  # 1 of 2
    assert sum(log[f"success_rate_{name}"] for name in ACHIEVEMENTS) == pytest.approx(100.0)
    assert log["crafter_score"] == pytest.approx(math.exp(2 * math.log(51) / 22) - 1)  # by hand
    with pytest.raises(RuntimeError, match="reset"):
        env.step(NOOP)  # the episode is over


def test_length_end_is_truncation_death_is_termination():
    env = small_env()
    env.reset()
    _, _, terminated, truncated, info = env.step(NOOP)
    assert not terminated and not truncated and "episode_log" not in info
    env._env._player.health = 0  # crafter counts health <= 0 as death
    _, _, terminated, truncated, info = env.step(NOOP)
    assert terminated and not truncated and "episode_log" in info


def test_state_dict_round_trip_continues_tally():
    env = small_env()
    # Three earlier episodes, all of which collected wood (hand-made, so the tally is non-trivial).
    env.load_state_dict({"episodes": 3, "unlocked": dict.fromkeys(ACHIEVEMENTS, 0) | {"collect_wood": 3}})
    env.reset()
    _, info = run_episode(env)  # noop for 20 steps unlocks nothing
    assert info["episode_log"]["success_rate_collect_wood"] == pytest.approx(75.0)
    state = json.loads(json.dumps(env.state_dict()))  # plain data: survives JSON
    assert state["episodes"] == 4

    resumed = small_env()
    resumed.load_state_dict(state)
    assert resumed.state_dict() == state
    resumed.reset()
    _, info = run_episode(resumed)
    log = info["episode_log"]
    assert log["success_rate_collect_wood"] == pytest.approx(60.0)  # 3 of 5 episodes
    assert log["crafter_score"] == pytest.approx(math.exp(math.log(61) / 22) - 1)
    assert resumed.state_dict()["episodes"] == 5


def test_load_state_dict_rejects_inconsistent_tally():
    env = small_env()
    with pytest.raises(ValueError):
        env.load_state_dict({"episodes": 1, "unlocked": {"collect_wood": 1}})
    with pytest.raises(ValueError, match="inconsistent"):
        env.load_state_dict({"episodes": 1, "unlocked": dict.fromkeys(ACHIEVEMENTS, 2)})


def test_insertion_ordered_set_keeps_order():
    items = crafter_env._InsertionOrderedSet()
    for value in (5, 1, 4, 2):
        items.add(value)
    items.remove(1)
    items.add(1)
    assert list(items) == [5, 4, 2, 1] and len(items) == 4 and 4 in items
    with pytest.raises(KeyError):
        items.remove(99)


# ----------------------------------------------------------------------------- determinism

# One run: seeded through reset(seed=...), 500 fixed actions, a reset at every episode end. The
# ballast shifts memory addresses between the two processes, which changed crafter's creature
# order (and so the worlds) before the insertion-ordered containers.
_RUN = """
import hashlib, sys
import numpy as np
from envs.crafter import Crafter
ballast = [object() for _ in range(int(sys.argv[1]))]
env = Crafter("reward", seed=None, length=150)
digest = hashlib.sha256()
obs, _ = env.reset(seed=7)
digest.update(obs["image"].tobytes())
for action in np.random.RandomState(0).randint(17, size=500):
    obs, reward, terminated, truncated, _ = env.step(action)
    digest.update(obs["image"].tobytes() + repr((reward, terminated, truncated)).encode())
    if terminated or truncated:
        obs, _ = env.reset()
        digest.update(obs["image"].tobytes())
print(digest.hexdigest())
"""


@pytest.mark.slow
def test_same_seed_same_episodes_across_processes():
    environ = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    runs = [
        subprocess.Popen(
            [sys.executable, "-c", _RUN, str(ballast)],
            cwd=REPO,
            env=environ,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for ballast in (0, 5000)
    ]
    outputs = [run.communicate(timeout=300) for run in runs]
    for run, (_, stderr) in zip(runs, outputs):
        assert run.returncode == 0, stderr
    digests = [stdout.strip() for stdout, _ in outputs]
    assert len(digests[0]) == 64 and digests[0] == digests[1]
