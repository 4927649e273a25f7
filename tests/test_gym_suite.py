"""The gym_ suite: what gymnasium registers becomes the dict observations the agent reads, and
classic-control envs (Box and Discrete actions) train, checkpoint and resume."""

import json

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

import dreamer
import envs
import tools
from tests import synthetic  # noqa: F401  (registers TinyCamera-v0)

VECTOR_KEYS = [
    "--encoder.mlp_keys",
    "vector",
    "--decoder.mlp_keys",
    "vector",
    "--encoder.cnn_keys",
    "$^",
    "--decoder.cnn_keys",
    "$^",
]


class TupleObs(gymnasium.Env):
    observation_space = spaces.Tuple((spaces.Discrete(2), spaces.Discrete(3)))
    action_space = spaces.Discrete(2)


class MultiDiscreteAction(gymnasium.Env):
    observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = spaces.MultiDiscrete([2, 3])


class ReservedKey(gymnasium.Env):
    observation_space = spaces.Dict({"reward": spaces.Box(-1.0, 1.0, (1,), np.float32)})
    action_space = spaces.Discrete(2)


for _name, _cls in [
    ("TupleObs-v0", TupleObs),
    ("MultiDiscreteAction-v0", MultiDiscreteAction),
    ("ReservedKey-v0", ReservedKey),
]:
    if _name not in gymnasium.registry:
        gymnasium.register(_name, entry_point=_cls)


def env_config(size=(16, 16), action_repeat=1, time_limit=None):
    return {"size": list(size), "action_repeat": action_repeat, "time_limit": time_limit}


def test_box_observation_becomes_vector_and_pendulum_truncates_at_its_own_limit():
    env = envs.make_env("gym_Pendulum-v1", env_config(), seed=0)
    obs, _ = env.reset(seed=3)
    assert set(obs) == {"vector"} and obs["vector"].dtype == np.float32 and obs["vector"].shape == (3,)
    cos, sin, _ = obs["vector"]
    assert abs(cos**2 + sin**2 - 1.0) < 1e-5  # Pendulum's (cos th, sin th, th dot)
    assert env.observation_space["vector"].shape == (3,)
    assert env.action_space.low[0] == -1.0 and env.action_space.high[0] == 1.0  # [-2, 2] torque, normalised
    steps = 0
    while True:
        obs, reward, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
        steps += 1
        if terminated or truncated:
            break
    # Pendulum-v1 is registered with max_episode_steps 200: gymnasium's TimeLimit ends it, as a truncation
    assert (steps, terminated, truncated) == (200, False, True)
    env.close()


def test_action_repeat_sums_rewards_and_stops_at_the_episode_end():
    single = envs.make_env("gym_Pendulum-v1", env_config(action_repeat=1), seed=0)
    repeated = envs.make_env("gym_Pendulum-v1", env_config(action_repeat=3), seed=0)
    single.reset(seed=5)
    repeated.reset(seed=5)
    action = np.array([0.5], np.float32)
    by_hand = sum(single.step(action)[1] for _ in range(3))
    obs_single = single.step(action)[0]  # the 4th single step
    obs, reward, *_ = repeated.step(action)
    assert reward == pytest.approx(by_hand, rel=1e-6)
    assert not np.allclose(obs["vector"], obs_single["vector"])  # 3 steps taken, not 4
    steps = 1
    while not any(repeated.step(action)[2:4]):
        steps += 1
    assert steps + 1 == 67  # ceil(200 / 3): the last repeat stops at the 200th frame


def test_discrete_actions_are_one_hot():
    env = envs.make_env("gym_CartPole-v1", env_config(), seed=0)
    assert env.action_space.shape == (2,) and env.action_space.discrete
    env.reset(seed=0)
    env.step(np.array([0.0, 1.0], np.float32))
    with pytest.raises(ValueError, match="one-hot"):
        env.step(np.array([0.5, 0.5], np.float32))


def test_uint8_frame_becomes_the_image_key_resized():
    env = envs.make_env("gym_TinyCamera-v0", env_config(size=(16, 16)), seed=0)
    obs, _ = env.reset()
    assert set(obs) == {"image"} and obs["image"].shape == (16, 16, 3) and obs["image"].dtype == np.uint8
    assert env.observation_space["image"].shape == (16, 16, 3)
    assert obs["image"][:, :7, 1].min() == 200 and obs["image"][:, 9:, 1].max() == 40  # the split kept
    assert (obs["image"][..., 0] == 0).all()
    obs, *_ = env.step(np.array([1.0, 0.0], np.float32))
    assert (obs["image"][..., 0] == 40).all()


def test_module_prefix_imports_the_module_that_registers_the_env():
    env = envs.make_env("gym_tests.synthetic:PushRight-v0", env_config(), seed=0)
    obs, _ = env.reset()
    assert set(obs) == {"position"} and obs["position"].dtype == np.float32


@pytest.mark.parametrize(
    "task, match",
    [
        ("gym_TupleObs-v0", r"the observation space is Tuple .*supported: Box, Discrete, or a Dict of them"),
        ("gym_MultiDiscreteAction-v0", r"the action space is MultiDiscrete .*supported: a 1-d Box or Discrete"),
        ("gym_ReservedKey-v0", r"observation keys \['reward'\] clash"),
        ("gym_Pendulm-v1", r"no env 'Pendulm-v1' registered.*Did you mean Pendulum-v1"),
        ("gym_no_such_module:Thing-v0", r"cannot import module 'no_such_module'"),
    ],
)
def test_bad_envs_get_one_line(task, match):
    with pytest.raises(envs.UnknownTaskError, match=match):
        envs.make_env(task, env_config(), seed=0)


def test_cli_says_one_line_for_an_unsupported_space_and_for_keys_no_regex_selects(tmp_path, capsys):
    assert dreamer.main(["--configs", "tiny", "--task", "gym_TupleObs-v0", "--logdir", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Tuple" in err
    # a regex set on purpose that selects nothing is not replaced: the line says what to set
    assert (
        dreamer.main(
            [
                "--configs",
                "tiny",
                "--task",
                "gym_Pendulum-v1",
                "--encoder.mlp_keys",
                "position",
                "--logdir",
                str(tmp_path / "b"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "observes vector [3]" in err and "--encoder.mlp_keys 'vector' --decoder.mlp_keys 'vector'" in err


def test_keys_left_at_their_defaults_fit_the_task_as_dreamerv3_routes_them():
    config = tools.load_config(["tiny"], ["--task", "gym_CartPole-v1"])
    fitted, lines = dreamer.fit_to_env(config, {"vector": (4,)}, discrete=True)
    assert [fitted[p][k] for p in ("encoder", "decoder") for k in ("cnn_keys", "mlp_keys")] == [".*"] * 4
    assert (fitted.actor.dist, fitted.actor.std) == ("onehot", "none") and len(lines) == 2
    assert "vector -> MLP" in lines[0] and "one-hot actor" in lines[1]
    # an image the default regex selects: nothing changes; continuous actions keep the Gaussian
    same, lines = dreamer.fit_to_env(config, {"image": (64, 64, 3), "vector": (4,)}, discrete=False)
    assert same.to_dict() == config.to_dict() and lines == []
    # set on purpose, never changed (the Dreamer constructor then says why they do not fit)
    chosen = tools.load_config(["tiny"], ["--actor.dist", "onehot", "--actor.std", "none", "--encoder.mlp_keys", "x"])
    kept, lines = dreamer.fit_to_env(chosen, {"vector": (4,)}, discrete=False)
    assert kept.to_dict() == chosen.to_dict() and lines == []


@pytest.mark.slow
@pytest.mark.parametrize("task", ["gym_Pendulum-v1", "gym_CartPole-v1"])
def test_a_classic_control_task_trains_with_the_tiny_block_and_nothing_else(tmp_path, task, capsys):
    assert (
        dreamer.main(
            ["--configs", "tiny", "--task", task, "--steps", "300", "--log_every", "100", "--logdir", str(tmp_path)]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "every key routed by its rank" in err and (("one-hot actor" in err) == ("Cart" in task))
    assert any("model_loss" in m for m in read_metrics(tmp_path))
    saved = tools.read_blocks(tmp_path / "config.yaml")
    assert saved["encoder"]["mlp_keys"] == ".*" and saved["actor"]["dist"] == ("onehot" if "Cart" in task else "normal")


def read_metrics(logdir):
    return [json.loads(line) for line in (logdir / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
@pytest.mark.parametrize(
    "task, actor",
    [
        ("gym_Pendulum-v1", ["--actor.dist", "normal"]),
        ("gym_CartPole-v1", ["--actor.dist", "onehot", "--actor.std", "none"]),
    ],
)
def test_classic_control_trains_checkpoints_and_resumes(tmp_path, task, actor, capsys):
    args = [
        "--task",
        task,
        *VECTOR_KEYS,
        *actor,
        "--use_plan",
        "False",
        "--action_repeat",
        "2",
        "--prefill",
        "100",
        "--checkpoint_every",
        "100",
        "--logdir",
        str(tmp_path),
    ]
    first = dreamer.train(tools.load_config(["tiny"], [*args, "--steps", "300"]))
    assert first["step"] == 150 and first["updates"] > 0
    err = capsys.readouterr().err  # the estimate line, once the first 20 updates are measured
    assert err.count("estimated wall time of the whole run on this machine") == 1
    episodes = sorted((tmp_path / "train_eps").glob("*.npz"))
    assert episodes
    stored = np.load(episodes[0])
    assert stored["vector"].shape[1:] == ((4,) if "Cart" in task else (3,))
    if "Pendulum" in task:  # tiny's time_limit 200 frames = 100 steps = Pendulum's own 200: a truncation
        assert stored["is_last"][-1] == 1 and stored["is_terminal"][-1] == 0 and len(stored["reward"]) == 101
    else:  # CartPole falls over under a random policy: a termination
        assert stored["is_terminal"][-1] == 1
    resumed = dreamer.train(tools.load_config(["tiny"], [*args, "--steps", "500"]))
    assert resumed["step"] == 250 and resumed["updates"] > first["updates"]
    steps = [m["step"] for m in read_metrics(tmp_path)]
    assert steps == sorted(steps) and steps[-1] <= 500
