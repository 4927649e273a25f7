"""End-to-end: the loop on tiny configs, checkpoint round trip, seeded determinism, resume after
SIGKILL, and a learning test on the synthetic PushRight environment."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

import dreamer
import tools
from tests import synthetic  # noqa: F401  (registers PushRight-v0)

ROOT = pathlib.Path(__file__).resolve().parents[1]
PUSH_RIGHT = [
    "--use_plan",
    "False",
    "--task",
    "gym_tests.synthetic:PushRight-v0",
    "--action_repeat",
    "1",
    "--time_limit",
    "50",
    "--encoder.mlp_keys",
    ".*",
    "--encoder.cnn_keys",
    "$^",
    "--decoder.mlp_keys",
    ".*",
    "--decoder.cnn_keys",
    "$^",
    "--device",
    "cpu",
]


def read_metrics(logdir):
    return [json.loads(line) for line in (pathlib.Path(logdir) / "metrics.jsonl").read_text().splitlines()]


def push_right_config(logdir, *extra):
    return tools.load_config(["tiny"], [*PUSH_RIGHT, "--logdir", str(logdir), *extra])


# The learning test's run (scripts/tests_learning/measure_push_right.py measures it over ten seeds).
# model_lr 1e-3 (the tiny block keeps DreamerV3's 1e-4): at batch 4 x 16 the reward head was still
# far from fit after 800 steps (reward loss ~2.5), and the actor followed that model into the left
# wall in 4 of 10 seeds; see test_tiny_agent_learns_push_right_and_a_frozen_actor_does_not.
LEARN_STEPS = 800
LEARN_ARGS = [
    "--steps",
    str(LEARN_STEPS),
    "--eval_every",
    str(LEARN_STEPS),
    "--eval_episode_num",
    "5",
    "--train_ratio",
    "64",
    "--log_every",
    "400",
    "--actor.entropy",
    "0.01",
    "--pretrain",
    "100",
    "--model_lr",
    "1e-3",
]
LEARN_SEEDS = (1, 2, 3)
LEARN_BAR = 30.0  # a return a constant push right of 0.25 earns (0.2: 25.5, 0.5: 40.5, 1: 45.5)


def push_right_final_return(logdir, seed: int, frozen_actor: bool = False, extra=()) -> float:
    """Train the learning test's run -> its final eval return (the mean of 5 greedy episodes).
    ``frozen_actor``: ``--actor.lr 0``, the actor keeps its initial weights while the world model
    and critic train as usual (the control). ``extra``: more overrides (the measuring script's variants)."""
    frozen = ["--actor.lr", "0"] if frozen_actor else []
    dreamer.train(push_right_config(logdir, *LEARN_ARGS, "--seed", str(seed), *extra, *frozen))
    evals = [m["eval_return"] for m in read_metrics(logdir) if "eval_return" in m]
    assert evals, "the run logged no evaluation"
    return evals[-1]


def test_seed_gives_identical_losses(tmp_path):
    runs = []
    for name in ("a", "b"):
        config = push_right_config(tmp_path / name, "--steps", "160", "--prefill", "100", "--log_every", "20")
        dreamer.train(config)
        runs.append([m for m in read_metrics(tmp_path / name) if "model_loss" in m])
    assert runs[0] and len(runs[0]) == len(runs[1])
    for a, b in zip(*runs):
        assert a["model_loss"] == b["model_loss"] and a["actor_loss"] == b["actor_loss"]


def push_right_batch() -> dict[str, np.ndarray]:
    """A fixed PushRight-shaped training batch [4, 16] (seeded): one episode start per sequence."""
    rng = np.random.default_rng(0)
    return {
        "position": rng.uniform(-1, 1, (4, 16, 1)).astype(np.float32),
        "action": rng.uniform(-1, 1, (4, 16, 1)).astype(np.float32),
        "reward": rng.standard_normal((4, 16)).astype(np.float32),
        "is_first": np.eye(16, dtype=np.float32)[None, 0].repeat(4, 0),
        "is_last": np.zeros((4, 16), np.float32),
        "is_terminal": np.zeros((4, 16), np.float32),
    }


def test_checkpoint_round_trip_gives_identical_next_loss(tmp_path):
    config = push_right_config(tmp_path)
    import envs

    env = envs.make_env(config.task, dreamer.env_config(config, dreamer.Schedule.from_config(config)), seed=0)
    device = torch.device("cpu")
    batch = push_right_batch()
    torch.manual_seed(0)
    agent = dreamer.Dreamer(env.observation_space, env.action_space, config, device)
    for _ in range(3):
        agent.update(batch)
    counters = {"step": 7}
    dreamer.write_checkpoint(tmp_path / "ckpt.pt", agent, counters, np.random.default_rng(1), env)
    torch.manual_seed(123)
    restored = dreamer.Dreamer(env.observation_space, env.action_space, config, device)
    loaded_counters = {}
    dreamer.load_checkpoint(tmp_path / "ckpt.pt", restored, loaded_counters, np.random.default_rng(5), env)
    assert loaded_counters == counters
    torch.manual_seed(9)
    expected = agent.update(batch)
    torch.manual_seed(9)
    actual = restored.update(batch)
    for key in ("model_loss", "actor_loss", "critic_loss", "return_p95"):
        assert torch.equal(expected[key], actual[key]), key


def test_actor_lr_0_freezes_the_actor_and_nothing_else(tmp_path):
    """The learning test's control: with ``--actor.lr 0`` ten updates leave every actor weight as
    it was (bit for bit), while the world model and the critic still move."""
    import envs

    config = push_right_config(tmp_path, "--actor.lr", "0")
    env = envs.make_env(config.task, dreamer.env_config(config, dreamer.Schedule.from_config(config)), seed=0)
    batch = push_right_batch()
    torch.manual_seed(0)
    agent = dreamer.Dreamer(env.observation_space, env.action_space, config, torch.device("cpu"))
    behavior = agent.behavior
    snapshot = lambda module: {k: v.detach().clone() for k, v in module.state_dict().items()}
    actor, critic, model = snapshot(behavior.actor), snapshot(behavior.critic), snapshot(agent.world_model)
    grad_norms = [float(agent.update(batch)["actor_grad_norm"]) for _ in range(10)]
    assert min(grad_norms) > 0  # the actor had gradients to follow
    assert all(torch.equal(v, behavior.actor.state_dict()[k]) for k, v in actor.items())
    assert not all(torch.equal(v, behavior.critic.state_dict()[k]) for k, v in critic.items())
    assert not all(torch.equal(v, agent.world_model.state_dict()[k]) for k, v in model.items())


def test_cpu_bfloat16_updates_track_the_fp32_losses():
    """cpu_precision 16 (bfloat16 autocast on CPU) on an image and vector model, six updates from
    the same weights and batch: the first update's world-model losses within 0.5% of fp32's, all
    six within 6% (critic too), the actor loss within 0.04; and not equal, so bf16 did run."""
    import gymnasium

    obs_space = gymnasium.spaces.Dict(
        {
            "image": gymnasium.spaces.Box(0, 255, (16, 16, 3), np.uint8),
            "position": gymnasium.spaces.Box(-1, 1, (2,), np.float32),
        }
    )
    action_space = gymnasium.spaces.Box(-1, 1, (2,), np.float32)
    rng = np.random.default_rng(0)
    batch = {
        "image": rng.integers(0, 256, (4, 16, 16, 16, 3), dtype=np.uint8),
        "position": rng.uniform(-1, 1, (4, 16, 2)).astype(np.float32),
        "action": rng.uniform(-1, 1, (4, 16, 2)).astype(np.float32),
        "reward": rng.standard_normal((4, 16)).astype(np.float32),
        "is_first": np.eye(16, dtype=np.float32)[None, 0].repeat(4, 0),
        "is_last": np.zeros((4, 16), np.float32),
        "is_terminal": np.zeros((4, 16), np.float32),
    }
    losses = {}
    for precision in (32, 16):
        config = tools.load_config(
            ["tiny"],
            [
                "--size",
                "[16, 16]",
                "--encoder.mlp_keys",
                "position",
                "--decoder.mlp_keys",
                "position",
                "--units",
                "64",
                "--encoder.cnn_depth",
                "8",
                "--decoder.cnn_depth",
                "8",
                "--cpu_precision",
                str(precision),
                "--device",
                "cpu",
            ],
        )
        torch.manual_seed(0)
        agent = dreamer.Dreamer(obs_space, action_space, config, torch.device("cpu"))
        runs = [agent.update(batch) for _ in range(6)]
        losses[precision] = {
            k: [float(m[k].detach()) for m in runs]
            for k in ("image_loss", "position_loss", "reward_loss", "kl", "actor_loss", "critic_loss")
        }
    assert losses[16] != losses[32]
    world = ("image_loss", "position_loss", "reward_loss", "kl")
    # The first update starts from the same weights and draws the same random numbers: what
    # differs is bf16's rounding alone. Later ones also inherit diverged weights and latent samples.
    for key in world:
        np.testing.assert_allclose(losses[16][key][0], losses[32][key][0], rtol=0.005, err_msg=key)
        np.testing.assert_allclose(losses[16][key], losses[32][key], rtol=0.06, err_msg=key)
    np.testing.assert_allclose(losses[16]["critic_loss"], losses[32]["critic_loss"], rtol=0.06)
    np.testing.assert_allclose(losses[16]["actor_loss"], losses[32]["actor_loss"], atol=0.04)
    with pytest.raises(ValueError, match=r"cpu_precision.*16 \(bfloat16 autocast\) or 32"):
        dreamer.Dreamer(
            obs_space, action_space, tools.load_config(["tiny"], ["--cpu_precision", "8"]), torch.device("cpu")
        )


def test_checkpoint_that_does_not_fit_is_a_clear_error(tmp_path):
    dreamer.train(push_right_config(tmp_path, "--steps", "110", "--prefill", "100"))
    with pytest.raises(tools.ConfigError, match="cannot resume"):
        dreamer.train(push_right_config(tmp_path, "--steps", "120", "--dyn_deter", "64"))


def test_resume_leaves_out_observation_keys_the_env_no_longer_has(tmp_path, capsys):
    # a dmc_proprio run from before DMC stopped rendering unread pixels stored an `image` per step
    dreamer.train(push_right_config(tmp_path, "--steps", "110", "--prefill", "100"))
    for path in (tmp_path / "train_eps").glob("*.npz"):
        with np.load(path) as data:
            episode = {k: data[k] for k in data.files}
        episode["image"] = np.zeros((len(episode["reward"]), 4, 4, 3), np.uint8)
        np.savez(path, **episode)
    dreamer.train(push_right_config(tmp_path, "--steps", "150", "--prefill", "100"))
    assert "hold image, which this env does not observe" in capsys.readouterr().err
    assert json.loads((tmp_path / "done.json").read_text())["frames"] == 150  # trained on to the end
    with np.load(next((tmp_path / "train_eps").glob("*.npz"))) as data:
        assert "image" in data.files  # the files on disk are left as they were


def test_resume_without_the_replay_says_the_prefill_will_not_run_again(tmp_path, capsys):
    # a checkpoint left behind by a logdir whose train_eps was deleted: its counter is past the prefill
    dreamer.train(push_right_config(tmp_path, "--steps", "110", "--prefill", "100"))
    for path in (tmp_path / "train_eps").glob("*.npz"):
        path.unlink()
    capsys.readouterr()
    dreamer.train(push_right_config(tmp_path, "--steps", "170", "--prefill", "100"))  # one 50-step episode
    err = capsys.readouterr().err
    assert "holds no episodes" in err and "without a prefill" in err and "checkpoint.pt" in err
    dreamer.train(push_right_config(tmp_path, "--steps", "180", "--prefill", "100"))  # an episode on disk again
    assert "holds no episodes" not in capsys.readouterr().err


def test_a_planner_checkpoint_that_does_not_fit_is_a_clear_error(tmp_path):
    planned = ["--use_plan", "True", "--prefill", "100"]
    dreamer.train(push_right_config(tmp_path, "--steps", "110", *planned))
    with pytest.raises(tools.ConfigError, match="cannot resume.*planner"):  # the meta critic's state differs
        dreamer.train(push_right_config(tmp_path, "--steps", "120", *planned, "--meta_return_norm", "True"))


@pytest.mark.slow
def test_tiny_agent_learns_push_right_and_a_frozen_actor_does_not(tmp_path):
    """The tiny agent learns to push right on PushRight; the same runs with the actor frozen at its
    initial weights (``--actor.lr 0``: the world model and the critic still train) do not.

    Returns (tests/synthetic.py): a uniform random policy earns 0 +- 12; pushing right at a constant
    0.2 earns 25.5, at 0.25 30.5, at 0.5 40.5, at 1 (the best) 45.5. The bar, 30, asks for a push of
    about 0.25 or more at every step. An untrained actor (output scale 1.0) acts as its random
    initialisation says, and that can be a push right: frozen, it earned 23.5 at best over ten seeds
    here (0 of 10 above 30; with the tiny block's model_lr 1e-4, up to 39, and 3 of 10 above the
    old bar of 25), while the learning actor earned 36.5 at worst (10 of 10 above 30). The numbers,
    the command and the machine: results/tests_learning/README.md.

    The known way this toy fails is the actor-saturation trap: an actor whose early updates push it
    to the left wall has its tanh mean saturate at -1, where the dynamics gradient through tanh
    vanishes, and the run ends near the worst return, -45, however long it trains (dreamerv3-torch's
    bounded normal has the same trap). With model_lr 1e-4 4 of 10 seeds fell into it (the reward
    head had not been fit when the actor moved); with 1e-3, none of 10. A trapped run fails the bar
    by ~75, a frozen one by ~7 or more: the rule "at least 2 of 3 seeds above the bar" tolerates one
    trapped seed, and the control fails it unless two of its three initial actors push right hard.
    ``pretrain`` 100 (DreamerV3's value; the tiny block uses 2) lets the reward head fit the
    prefill before the actor moves, and a larger entropy bonus keeps the early actor wide.
    """
    env = synthetic.PushRight()
    rng = np.random.default_rng(0)
    random_returns = []
    for _ in range(20):
        env.reset()
        total, done = 0.0, False
        while not done:
            _, reward, _, done, _ = env.step(rng.uniform(-1, 1, 1))
            total += reward
        random_returns.append(total)
    assert np.mean(random_returns) < 8.0
    learned = [push_right_final_return(tmp_path / f"real{seed}", seed) for seed in LEARN_SEEDS]
    frozen = [push_right_final_return(tmp_path / f"frozen{seed}", seed, frozen_actor=True) for seed in LEARN_SEEDS]
    need = len(LEARN_SEEDS) - 1
    assert sum(r > LEARN_BAR for r in learned) >= need, ("the agent did not learn", learned, frozen)
    assert sum(r > LEARN_BAR for r in frozen) < need, ("a frozen actor passes the bar", learned, frozen)


@pytest.mark.slow
def test_dmc_tiny_run_writes_metrics_checkpoints_and_resumes_after_sigkill(tmp_path):
    logdir = tmp_path / "run"
    cmd = [
        sys.executable,
        "dreamer.py",
        "--configs",
        "dmc_vision",
        "tiny",
        "--task",
        "dmc_cartpole_swingup",
        "--steps",
        "700",
        "--time_limit",
        "100",
        "--checkpoint_every",
        "100",
        "--log_every",
        "100",
        "--logdir",
        str(logdir),
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.time() + 300
    episodes = lambda: sorted((logdir / "train_eps").glob("*.npz")) if (logdir / "train_eps").exists() else []
    while time.time() < deadline and not (len(episodes()) >= 3 and (logdir / "checkpoint.pt").exists()):
        assert proc.poll() is None, proc.stdout.read().decode()
        time.sleep(0.5)
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = episodes()
    assert len(before) >= 3
    checkpoint_step = torch.load(logdir / "checkpoint.pt", weights_only=False)["counters"]["step"]
    result = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Resuming" in result.stderr and f"{len(before)} episodes" in result.stderr
    after = episodes()
    assert set(before) <= set(after) and len(after) > len(before)
    final = torch.load(logdir / "checkpoint.pt", weights_only=False)["counters"]
    assert final["step"] == 350 and final["step"] > checkpoint_step
    metrics = read_metrics(logdir)
    steps = [m["step"] for m in metrics if "model_loss" in m]
    assert steps == sorted(steps) and len(set(steps)) == len(steps)  # resumed logging does not repeat steps
    assert {
        "model_loss",
        "kl",
        "prior_entropy",
        "posterior_entropy",
        "fps",
        "updates_per_second",
        "actor_loss",
        "critic_loss",
        "image_loss",
        "reward_loss",
        "cont_loss",
    } <= set().union(*metrics)
    assert list(logdir.glob("events.out.tfevents.*"))
    assert (logdir / "config.yaml").exists()


# --------------------------------------------------------------------------- stop requests


def start_and_signal_when(cmd, marker: str, timeout: float = 300.0, delay: float = 0.0):
    """Start ``cmd``, wait until its stderr prints ``marker`` (and ``delay`` seconds more), send
    SIGTERM -> ``(process, seconds from SIGTERM to exit, stderr)``."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines, deadline = [], time.time() + timeout
    for line in proc.stderr:
        lines.append(line)
        if marker in line or time.time() > deadline:
            break
    assert any(marker in line for line in lines), "".join(lines)[-2000:]
    time.sleep(delay)
    sent = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    rest = proc.communicate(timeout=120)[1]
    return proc, time.monotonic() - sent, "".join(lines) + rest


@pytest.mark.slow
def test_sigterm_during_pretrain_stops_within_seconds_and_the_resumed_run_does_the_rest(tmp_path):
    logdir = tmp_path / "run"
    cmd = [
        sys.executable,
        "dreamer.py",
        "--configs",
        "tiny",
        *PUSH_RIGHT,
        "--steps",
        "130",
        "--prefill",
        "100",
        "--pretrain",
        "400",
        "--logdir",
        str(logdir),
    ]
    proc, seconds, stderr = start_and_signal_when(cmd, "pretraining: 400 updates", delay=2.0)
    assert proc.returncode == 0 and seconds < 15, (proc.returncode, seconds, stderr[-2000:])
    assert "stopped at step" in stderr and "rerun the same command to resume" in stderr
    counters = torch.load(logdir / "checkpoint.pt", weights_only=False)["counters"]
    assert counters["pretrain_done"] < 400 and not (logdir / tools.DONE_MARKER).exists()
    result = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert f"pretraining: {400 - counters['pretrain_done']} updates" in result.stderr
    final = torch.load(logdir / "checkpoint.pt", weights_only=False)["counters"]
    assert final["pretrain_done"] == 400 and final["step"] == 130 and (logdir / tools.DONE_MARKER).exists()


def test_a_stop_request_abandons_an_evaluation(tmp_path):
    import envs

    config = push_right_config(tmp_path)
    env = envs.make_env(config.task, dreamer.env_config(config, dreamer.Schedule.from_config(config)), seed=0)
    agent = dreamer.Dreamer(env.observation_space, env.action_space, config, torch.device("cpu"))
    calls = []
    should_stop = lambda: calls.append(1) or len(calls) > 30  # a request arrives at step 30
    assert dreamer.run_episodes(env, agent, 3, seed=0, time_limit=50, should_stop=should_stop) is None
    assert len(calls) == 31 and agent.training  # stopped mid-episode, back in train mode
    summaries = dreamer.run_episodes(env, agent, 2, seed=0, time_limit=50)
    assert len(summaries) == 2 and all(s["eval_length"] == 50 for s in summaries)


def test_a_stop_request_ends_the_meta_heads_ppo_update_between_epochs():
    import planner

    torch.manual_seed(0)
    actor, critic = planner.meta.CategoricalPolicy(4, 3, 8), planner.ppo.ValueNet(4, 8)
    batch = {
        "obs": torch.randn(16, 4),
        "action": torch.randint(0, 3, (16,)),
        "log_prob": torch.full((16,), -1.1),
        "advantage": torch.randn(16),
        "return": torch.randn(16),
    }
    opt = torch.optim.Adam([*actor.parameters(), *critic.parameters()], 1e-3)
    asked = []
    metrics = planner.ppo.ppo_update(
        actor,
        critic,
        opt,
        batch,
        num_epochs=30,
        sub_batch_size=8,
        clip_epsilon=0.2,
        entropy_eps=0.0,
        should_stop=lambda: asked.append(1) or len(asked) >= 2,
    )
    assert metrics["minibatches"] == 2 * 2  # two epochs of two minibatches, then stop


@pytest.mark.slow
def test_sigterm_during_an_update_burst_keeps_the_unrun_updates_for_the_resumed_run(tmp_path):
    logdir = tmp_path / "run"
    # train_ratio 6400 at batch 4 x 16: 100 updates after every policy step.
    cmd = [
        sys.executable,
        "dreamer.py",
        "--configs",
        "tiny",
        *PUSH_RIGHT,
        "--steps",
        "80",
        "--prefill",
        "60",
        "--pretrain",
        "1",
        "--train_ratio",
        "6400",
        "--logdir",
        str(logdir),
    ]
    proc, seconds, stderr = start_and_signal_when(cmd, "pretraining: 1 updates", delay=2.0)
    assert proc.returncode == 0 and seconds < 15, (proc.returncode, seconds, stderr[-2000:])
    counters = torch.load(logdir / "checkpoint.pt", weights_only=False)["counters"]
    assert counters["train_credit"] >= 1 and counters["step"] < 80  # stopped inside a burst; the rest is owed
    owed = counters["updates"] + counters["train_credit"]
    result = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-2000:]
    final = torch.load(logdir / "checkpoint.pt", weights_only=False)["counters"]
    steps_left = 80 - counters["step"]
    assert final["updates"] == pytest.approx(owed + 100 * steps_left, abs=1)  # none lost, none repeated


def test_a_new_peak_is_credited_to_the_phase_that_set_it():
    import machine

    peaks = machine.PeakByPhase()
    peaks.mark("before")
    # past the process's peak so far (earlier tests may have set it) by 400 MB, written so resident
    # (what the process frees meanwhile can take some of that margin back, not most of it)
    size = max(0, machine.peak_resident_bytes() - machine.resident_memory_bytes()) + 400 * 2**20
    block = np.ones(size, np.uint8)
    peaks.mark("allocate")
    del block
    peaks.mark("after")  # freed: no new peak
    rises = peaks.metrics()
    assert rises["memory_peak_rise_mib_allocate"] >= 150 and "memory_peak_rise_mib_after" not in rises


def test_every_log_carries_memory_and_a_leak_warns_once(tmp_path, monkeypatch, capsys):
    """memory_rss_gib and replay_gib in every periodic log; a normal tiny run does not warn, and a
    synthetic leak (the loop's test hook keeps 128 MB more alive at every log) warns once, naming the
    figures."""
    # factor 1.2 for both: a test worker's baseline is whatever earlier tests left resident, so the
    # bar is relative; 9 logs after prefill leak 9 x 128 MB in the second run
    args = (
        "--steps",
        "200",
        "--prefill",
        "60",
        "--log_every",
        "20",
        "--train_ratio",
        "8",
        "--memory_warn_factor",
        "1.2",
    )
    dreamer.train(push_right_config(tmp_path / "normal", *args))
    logs = [m for m in read_metrics(tmp_path / "normal") if "fps" in m]
    assert logs and all(m["memory_rss_gib"] > 0.05 and "replay_gib" in m for m in logs)
    replay = [m["replay_gib"] for m in logs]
    assert replay == sorted(replay) and replay[-1] > replay[0] > 0  # grows with the stored steps
    assert "resident memory" not in capsys.readouterr().err
    monkeypatch.setenv("DREAMER_TEST_LEAK_MB", "128")
    dreamer.train(push_right_config(tmp_path / "leak", *args))
    err = capsys.readouterr().err
    assert err.count("warning: resident memory") == 1 and "after prefill" in err and "memory_warn_factor" in err


@pytest.mark.slow
def test_the_loop_names_the_phase_that_raised_the_peak(tmp_path):
    """In a fresh process (a test worker's own peak could hide a tiny run's): the test hook keeps 128 MB
    more alive at every periodic log, so the log phase is credited with most of the peak's rise."""
    cmd = [sys.executable, "dreamer.py", "--configs", "tiny", *PUSH_RIGHT, "--logdir", str(tmp_path / "run")]
    cmd += ["--steps", "200", "--prefill", "60", "--log_every", "20", "--train_ratio", "8", "--memory_warn_factor", "0"]
    env = {**os.environ, "DREAMER_TEST_LEAK_MB": "128"}
    result = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    last = [m for m in read_metrics(tmp_path / "run") if "fps" in m][-1]
    rises = {k: v for k, v in last.items() if k.startswith("memory_peak_rise_mib_")}
    assert rises.get("memory_peak_rise_mib_log", 0) >= 8 * 128, (rises, last)  # 10 logs, each 128 MB past the last peak
    assert max(rises, key=rises.get) == "memory_peak_rise_mib_log" and rises.get("memory_peak_rise_mib_learn", 0) > 0
