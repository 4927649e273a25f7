"""results/cpu's tools: the no-learning probes (the forward reflex, the floor the sizing bar is read
against, results/cpu/sizing.md) on a real maze_cpu-sized MiniWorld maze, and the run comparison."""

from __future__ import annotations

import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "results" / "cpu"))
import random_probe  # noqa: E402


@pytest.fixture(scope="module")
def env():
    args = random_probe.parser().parse_args(["--forward", "0.3", "--turn", "30", "--range", "3.75",
                                             "--baseline", "-1"])
    maze = random_probe.make_env(args)
    yield maze
    maze.close()


def run_episode(env, seed, act):
    env.reset(seed=seed)
    actions, done = [], False
    while not done:
        action = act()
        actions.append(action)
        _, _, term, trunc, info = env.step(action)
        done = term or trunc
    return np.array(actions), info["episode_log"]["map_coverage"]


def test_reflex_walks_ahead_turns_only_when_stopped_and_covers_more_than_random(env):
    rng = np.random.default_rng(0)
    reflex = random_probe.ForwardReflex(env, rng)
    reflex_coverage, random_coverage = [], []
    for seed in range(4):
        reflex.reset()
        actions, coverage = run_episode(env, seed, reflex)
        reflex_coverage.append(coverage)
        turning = actions[:, 2] != 0
        assert set(map(tuple, actions[~turning])) == {(1.0, 0.0, 0.0)}     # full steps ahead otherwise
        # a turn lasts 1-3 steps and then it walks again: a turn, which moves nothing, never counts
        # as being stopped by a wall (it would turn forever in place)
        runs = np.diff(np.flatnonzero(np.diff(np.r_[0, turning.astype(int), 0])))[::2]
        assert runs.max() <= 3 and turning.mean() < 0.5
        _, coverage = run_episode(env, seed, lambda: rng.uniform(-1, 1, 3))
        random_coverage.append(coverage)
    assert np.mean(reflex_coverage) > 1.5 * np.mean(random_coverage)


def test_same_run_finds_equal_trainings_and_names_what_differs(tmp_path):
    """results/cpu/same_run.py: equal values -> 0 differ (speed metrics ignored), one changed value
    -> that metric and step, compared only up to the last step both logged."""
    import json

    import same_run   # results/cpu is on the path (above)

    a = [{"step": 100, "model_loss": 2.5, "fps": 10.0}, {"step": 200, "model_loss": 2.0, "kl": 1.0}]
    b = [{"step": 100, "model_loss": 2.5, "fps": 99.0}, {"step": 200, "model_loss": 2.0, "kl": 1.0},
         {"step": 300, "model_loss": 7.0}]
    def write(name, rows):
        (tmp_path / name).write_text("".join(json.dumps(r) + "\n" for r in rows))
        return str(tmp_path / name)

    assert same_run.main([write("a", a), write("b", b)]) == 0          # step 300 is past a's last
    b[1]["kl"] = 1.5
    count, differ, last = same_run.compare(same_run.values(tmp_path / "a"), same_run.values(pathlib.Path(write("b", b))))
    assert (count, differ, last) == (3, [(200.0, "kl")], 200.0)
    assert same_run.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 1
