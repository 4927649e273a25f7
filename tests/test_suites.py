"""Every suite through the factory yields the observation dict the agent expects, and the tiny
agent trains, logs and resumes on Crafter and on the maze."""

import json

import numpy as np
import pytest

import dreamer
import envs
import networks
import tools


def factory_env(blocks, *argv):
    config = tools.load_config(blocks, list(argv))
    schedule = dreamer.Schedule.from_config(config)
    return config, envs.make_env(config.task, dreamer.env_config(config, schedule), seed=0)


@pytest.mark.parametrize(
    "blocks, keys, discrete",
    [
        (["dmc_vision", "tiny"], {"image"}, False),
        (["crafter", "tiny"], {"image"}, True),
        (["maze", "tiny"], {"image", "map"}, False),
    ],
)
def test_factory_observations_fit_the_agent(blocks, keys, discrete):
    config, env = factory_env(blocks)
    obs, _ = env.reset(seed=0)
    assert set(obs) == keys
    for key in keys:
        assert obs[key].shape == (64, 64, 3) and obs[key].dtype == np.uint8
        assert env.observation_space[key].shape == (64, 64, 3)
    assert bool(getattr(env.action_space, "discrete", False)) == discrete
    cnn, mlp = networks.select_keys(
        {k: v.shape for k, v in env.observation_space.spaces.items()}, config.encoder.cnn_keys, config.encoder.mlp_keys
    )
    assert set(cnn) == keys and not mlp  # the block's regexes select every image
    action = np.eye(env.action_space.shape[0], dtype=np.float32)[0] if discrete else env.action_space.sample()
    obs, reward, terminated, truncated, _ = env.step(action)
    assert set(obs) == keys and np.isfinite(reward)
    env.close()


def test_unknown_suite_tasks():
    with pytest.raises(envs.UnknownTaskError, match="crafter_reward"):
        factory_env(["crafter", "tiny"], "--task", "crafter_rewrd")
    with pytest.raises(envs.UnknownTaskError, match="maze"):
        factory_env(["maze", "tiny"], "--task", "maze_big")


@pytest.mark.slow
@pytest.mark.parametrize("block, logged", [("crafter", "log_achievement_collect_wood"), ("maze", "boxes_found")])
def test_tiny_training_logs_and_resumes(tmp_path, block, logged):
    argv = [
        "--logdir",
        str(tmp_path),
        "--time_limit",
        "60",
        "--prefill",
        "60",
        "--log_every",
        "40",
        "--checkpoint_every",
        "1000",
        "--device",
        "cpu",
    ]
    dreamer.train(tools.load_config([block, "tiny"], [*argv, "--steps", "120"]))
    first = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert any(logged in m for m in first) and any("model_loss" in m for m in first)
    episodes = len(list((tmp_path / "train_eps").glob("*.npz")))
    assert episodes == 2
    import torch

    planner_before = torch.load(tmp_path / "checkpoint.pt", weights_only=False)["planner"]
    counters = dreamer.train(tools.load_config([block, "tiny"], [*argv, "--steps", "200"]))
    assert counters["step"] == 200 and counters["episodes"] >= 3
    metrics = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert metrics[: len(first)] == first and metrics[-1]["step"] > first[-1]["step"]
    # The planner (on by default) logged its metrics and its meta-head kept training across the resume.
    assert any("plan_replans" in m for m in metrics) and any("plan_latency_median" in m for m in metrics)
    planner_after = torch.load(tmp_path / "checkpoint.pt", weights_only=False)["planner"]
    assert planner_after["counters"]["updates"] > planner_before["counters"]["updates"] > 0


@pytest.mark.slow
@pytest.mark.parametrize(
    "blocks",
    [
        ["dmc_vision", "tiny", "plan_mpc"],
        ["crafter", "tiny", "plan_mpc"],
        ["maze", "tiny", "plan_mpc"],
        ["dmc_vision", "tiny", "score_entropy_head"],
    ],
)
def test_planner_variants_run_end_to_end(tmp_path, blocks):
    argv = [
        "--logdir",
        str(tmp_path),
        "--time_limit",
        "40",
        "--prefill",
        "40",
        "--steps",
        "120",
        "--log_every",
        "40",
        "--device",
        "cpu",
        "--eval_every",
        "120",
        "--eval_plan",
        "True",
    ]
    config = tools.load_config(blocks, argv)
    dreamer.train(config)
    metrics = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    episodes = [m for m in metrics if "plan_replans" in m]
    assert episodes and "eval_return" in metrics[-1] and "eval_plan_replans" in metrics[-1]
    if config.plan_mpc:  # MPC replans at every step: one plan per step, plan length 1
        # every logged planning episode (dmc's 60 policy steps log one; it was skipped by episodes[1:])
        length = dreamer.Schedule.from_config(config).time_limit
        assert all(m["plan_replans"] == m["episode_length"] == length for m in episodes)
        assert all(m["plan_length_max"] == 1 for m in episodes)
