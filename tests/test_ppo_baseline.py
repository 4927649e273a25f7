"""The model-free PPO baseline (scripts/ppo.py): its heads, learning on a small discrete task,
stop/resume on the same logdir, config errors, and a tiny maze run."""

import importlib.util
import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import tools
from tests import synthetic  # noqa: F401  (registers PushRight-v0)

ROOT = pathlib.Path(__file__).resolve().parents[1]
torch.set_flush_denormal(True)
_spec = importlib.util.spec_from_file_location("ppo_baseline", ROOT / "scripts" / "ppo.py")
ppo_baseline = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ppo_baseline)

VECTOR_KEYS = ["--encoder.mlp_keys", ".*", "--encoder.cnn_keys", "$^", "--device", "cpu"]


class Corridor(gym.Env):
    """A discrete toy task (``Corridor-v0``): 11 cells at x = -1, -0.8, ..., 1, start at 0.

    Actions ``Discrete(3)``: left, stay, right (0.2 per step, walls at +-1). The reward of a step is
    the position it reaches; episodes last 20 steps. A uniform random policy random-walks around 0
    (mean return 0); going right all the way earns 0.2 + 0.4 + 0.6 + 0.8 + 16 x 1.0 = 18.
    """

    def __init__(self, length: int = 20):
        self.observation_space = spaces.Dict({"position": spaces.Box(-1.0, 1.0, (1,), np.float32)})
        self.action_space = spaces.Discrete(3)
        self._length, self._cell, self._t = length, 0, 0

    def _obs(self):
        return {"position": np.array([self._cell / 5.0], np.float32)}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self._cell, self._t = 0, 0
        return self._obs(), {}

    def step(self, action):
        self._cell = int(np.clip(self._cell + int(action) - 1, -5, 5))
        self._t += 1
        return self._obs(), self._cell / 5.0, False, self._t >= self._length, {}


if "Corridor-v0" not in gym.registry:
    gym.register("Corridor-v0", entry_point=Corridor)


def read_metrics(logdir):
    return [json.loads(line) for line in (pathlib.Path(logdir) / "metrics.jsonl").read_text().splitlines()]


def head_config(*extra):
    return tools.load_config([], ["--ppo.cnn_depth", "4", "--ppo.cnn_units", "16", "--ppo.mlp_units", "8", *extra])


# --------------------------------------------------------------------------- heads


def test_continuous_head_shapes_finite_log_probs_and_clipped_env_actions():
    torch.manual_seed(0)
    shapes = {"image": (64, 64, 3), "map": (64, 64, 3), "velocity": (5,)}
    box = spaces.Box(-1.0, 1.0, (3,), np.float32)
    net = ppo_baseline.ActorCritic(shapes, box, "image|map", "velocity", head_config().ppo)
    assert set(net.cnn_shapes) == {"image", "map"} and set(net.mlp_shapes) == {"velocity"}
    obs = {
        "image": torch.randint(0, 256, (7, 64, 64, 3), dtype=torch.uint8),
        "map": torch.randint(0, 256, (7, 64, 64, 3), dtype=torch.uint8),
        "velocity": torch.randn(7, 5) * 100,
    }
    feat = net.features(obs)
    policy, value = net.dist(feat), net.value(feat)
    action = policy.sample((50,)).reshape(350, 3)  # many samples: some fall outside [-1, 1]
    assert value.shape == (7,) and policy.sample().shape == (7, 3)
    log_prob = net.dist(feat.repeat(50, 1)).log_prob(action)
    assert log_prob.shape == (350,) and torch.isfinite(log_prob).all()
    assert policy.entropy().shape == (7,) and torch.isfinite(policy.entropy()).all()
    # Initial std 1 (log std 0): entropy of a 3-d unit Gaussian.
    assert torch.allclose(policy.entropy(), torch.full((7,), 1.5 * math.log(2 * math.pi * math.e)), atol=1e-5)
    env_action = net.env_action(action)
    assert (action.abs() > 1).any() and env_action.min() >= -1.0 and env_action.max() <= 1.0
    inside = action.abs() <= 1
    assert torch.equal(env_action[inside], action[inside])


def test_discrete_head_gives_one_hot_env_actions_and_index_log_probs():
    torch.manual_seed(0)
    import envs

    env = envs.make_env("gym_Corridor-v0", {"size": [64, 64], "action_repeat": 1, "time_limit": 20}, seed=0)
    assert env.action_space.discrete
    shapes = {k: v.shape for k, v in env.observation_space.spaces.items()}
    net = ppo_baseline.ActorCritic(shapes, env.action_space, "$^", ".*", head_config().ppo)
    obs, _ = env.reset(seed=0)
    feat = net.features({k: torch.as_tensor(v)[None].repeat(4, 1) for k, v in obs.items()})
    policy = net.dist(feat)
    action = policy.sample()
    assert action.shape == (4,) and action.dtype == torch.long and ((0 <= action) & (action < 3)).all()
    assert policy.log_prob(action).shape == (4,) and torch.isfinite(policy.log_prob(action)).all()
    # The policy head starts near uniform (output gain 0.01): entropy close to log 3.
    assert torch.allclose(policy.entropy(), torch.full((4,), math.log(3)), atol=1e-2)
    one_hot = net.env_action(action)
    assert one_hot.shape == (4, 3) and torch.equal(one_hot.sum(-1), torch.ones(4))
    env.step(one_hot[0].numpy())  # the env's OneHotAction wrapper accepts it
    env.close()


def test_encoder_keys_that_select_nothing_are_a_config_error():
    box = spaces.Box(-1.0, 1.0, (3,), np.float32)
    with pytest.raises(tools.ConfigError, match="select none"):
        ppo_baseline.ActorCritic({"image": (64, 64, 3)}, box, "$^", "$^", head_config().ppo)
    with pytest.raises(tools.ConfigError, match="too small"):
        ppo_baseline.ActorCritic({"image": (16, 16, 3)}, box, "image", "$^", head_config().ppo)
    small = ppo_baseline.ActorCritic({"image": (32, 32, 3)}, box, "image", "$^", head_config().ppo)  # maze_small
    assert small.features({"image": torch.zeros(2, 32, 32, 3, dtype=torch.uint8)}).shape[0] == 2


def test_reward_scaler_divides_by_the_return_std_and_resets_on_episode_end():
    scaler = ppo_baseline.RewardScaler(gamma=0.9, clip=10.0, enabled=True)
    returns, ret = [], 0.0
    for t in range(30):
        done = t % 10 == 9
        scaled = scaler(2.0, done)
        ret = ret * 0.9 + 2.0
        returns.append(ret)
        ret = 0.0 if done else ret
    assert math.isclose(scaled, 2.0 / math.sqrt(scaler.var + 1e-8))
    assert math.isclose(scaler.var, float(np.var(returns)), rel_tol=1e-3)  # count starts at 1e-4, not 0
    off = ppo_baseline.RewardScaler(gamma=0.9, clip=10.0, enabled=False)
    assert off(-123.0, False) == -123.0


# --------------------------------------------------------------------------- learning


def corridor_returns(policy, episodes=30, seed=0):
    env, rng, out = Corridor(), np.random.default_rng(seed), []
    for _ in range(episodes):
        obs, _ = env.reset()
        total, done = 0.0, False
        while not done:
            obs, reward, _, done, _ = env.step(policy(obs, rng))
            total += reward
        out.append(total)
    return out


@pytest.mark.slow
def test_ppo_learns_a_discrete_task_a_random_policy_does_not_solve(tmp_path):
    random_returns = corridor_returns(lambda obs, rng: int(rng.integers(3)))
    config = tools.load_config(
        [],
        [
            *VECTOR_KEYS,
            "--task",
            "gym_Corridor-v0",
            "--action_repeat",
            "1",
            "--time_limit",
            "20",
            "--steps",
            "8000",
            "--log_every",
            "1000",
            "--checkpoint_every",
            "1e9",
            "--logdir",
            str(tmp_path),
            "--ppo.rollout_length",
            "256",
            "--ppo.minibatch_size",
            "64",
            "--ppo.lr",
            "1e-3",
        ],
    )
    counters = ppo_baseline.train(config)
    assert counters["step"] == 8000 and counters["updates"] == 8000 // 256
    metrics = read_metrics(tmp_path)
    returns = [m["episode_return"] for m in metrics if "episode_return" in m]
    learned = float(np.mean(returns[-20:]))
    assert np.mean(random_returns) < 3.0
    assert learned > 14.0, (learned, np.mean(random_returns))
    assert {
        "ppo_policy_loss",
        "ppo_value_loss",
        "ppo_entropy",
        "ppo_approx_kl",
        "ppo_clip_fraction",
        "ppo_explained_variance",
        "fps",
        "episode_length",
        "episodes",
    } <= set().union(*metrics)


# --------------------------------------------------------------------------- runs


def run_script(*args, **kwargs):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "scripts/ppo.py", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=kwargs.get("timeout", 300),
    )


PUSH_RIGHT = [
    "--task",
    "gym_tests.synthetic:PushRight-v0",
    "--action_repeat",
    "2",
    "--time_limit",
    "100",
    *VECTOR_KEYS,
    "--ppo.rollout_length",
    "64",
    "--ppo.minibatch_size",
    "32",
    "--log_every",
    "100",
    "--checkpoint_every",
    "1e9",
]


@pytest.mark.slow
def test_stopped_run_resumes_from_its_step_without_repeating_metric_steps(tmp_path):
    """SIGINT stops the run after the current step with a checkpoint and exit 0; the rerun continues."""
    logdir = tmp_path / "run"
    cmd = [sys.executable, "scripts/ppo.py", *PUSH_RIGHT, "--steps", "1e6", "--logdir", str(logdir)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.time() + 120
    metrics_path = logdir / "metrics.jsonl"
    while time.time() < deadline and not (metrics_path.exists() and len(metrics_path.read_text().splitlines()) >= 4):
        assert proc.poll() is None, proc.stdout.read().decode()
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    output = proc.communicate(timeout=60)[0].decode()
    assert proc.returncode == 0, output[-3000:]
    stopped = torch.load(logdir / "checkpoint.pt", weights_only=False)
    step = stopped["counters"]["step"]
    assert 0 < step < 5e5 and stopped["rollout"]["pos"] == step % 64
    before = read_metrics(logdir)
    assert before[-1]["step"] <= step * 2

    target = (step // 50 + 3) * 50 * 2  # [frames]: three more PushRight episodes
    result = run_script(*PUSH_RIGHT, "--steps", str(target), "--logdir", str(logdir))
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"Resuming {logdir} at step {step}" in result.stderr
    final = torch.load(logdir / "checkpoint.pt", weights_only=False)["counters"]
    assert final["step"] == target // 2 and final["updates"] >= stopped["counters"]["updates"]
    metrics = read_metrics(logdir)
    assert metrics[: len(before)] == before  # the stopped run's lines are kept
    for key in ("episode_return", "fps"):
        steps = [m["step"] for m in metrics if key in m]
        assert steps, key
        assert steps == sorted(steps) and len(set(steps)) == len(steps), (key, steps)
    assert any(m["step"] > step * 2 for m in metrics if "episode_return" in m)
    # A finished run exits at once.
    again = run_script(*PUSH_RIGHT, "--steps", str(target), "--logdir", str(logdir))
    assert again.returncode == 0 and "has finished" in again.stderr
    assert read_metrics(logdir) == metrics
    done = tools.read_done_marker(logdir)  # the experiment runner skips it
    assert done is not None and done["frames"] >= target and done["reason"] == "steps"


def test_time_budget_stops_a_ppo_run_and_marks_it_done(tmp_path):
    logdir = tmp_path / "budget"
    start = time.monotonic()
    run = run_script(*PUSH_RIGHT, "--steps", "100000", "--time_budget", "3s", "--logdir", str(logdir))
    assert run.returncode == 0, run.stderr
    assert time.monotonic() - start < 60
    done = tools.read_done_marker(logdir)
    assert done["reason"] == "time_budget" and 3.0 <= done["elapsed_s"] < 10.0 and done["frames"] < 100000


def test_config_errors_exit_2_with_one_line(tmp_path, capsys):
    assert ppo_baseline.main(["--configs", "maze", "--ppo.rollout_lenght", "5", "--logdir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "ppo.rollout_length" in err
    assert (
        ppo_baseline.main([*VECTOR_KEYS, "--task", "gym_Corridor-v0", "--ppo.epochs", "0", "--logdir", str(tmp_path)])
        == 2
    )
    assert "ppo.epochs" in capsys.readouterr().err
    assert ppo_baseline.main(["--task", "nosuite_x", "--logdir", str(tmp_path / "b")]) == 2
    assert "unknown suite" in capsys.readouterr().err


@pytest.mark.slow
def test_maze_tiny_run_trains_and_logs_episode_and_maze_metrics(tmp_path):
    logdir = tmp_path / "maze"
    result = run_script("--configs", "maze", "tiny", "--steps", "600", "--logdir", str(logdir))
    assert result.returncode == 0, result.stderr[-3000:]
    metrics = read_metrics(logdir)
    episodes = [m for m in metrics if "episode_return" in m]
    assert len(episodes) == 3 and all(m["episode_length"] == 200 for m in episodes)
    assert {"boxes_found", "visited_fraction", "map_coverage", "success"} <= set(episodes[0])
    updates = [m for m in metrics if "ppo_policy_loss" in m]
    assert updates and all(math.isfinite(m["ppo_value_loss"]) for m in updates)
    assert (logdir / "config.yaml").exists() and list(logdir.glob("events.out.tfevents.*"))
    assert tools.read_blocks(logdir / "config.yaml")["ppo"]["rollout_length"] == 128
    counters = torch.load(logdir / "checkpoint.pt", weights_only=False)["counters"]
    assert {k: counters[k] for k in ("step", "updates", "episodes")} == {"step": 600, "updates": 4, "episodes": 3}
    assert counters["elapsed"] > 0
