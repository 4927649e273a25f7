"""DeepMind Control from pixels through the factory: real rendering, shapes, action bounds."""

import numpy as np
import pytest

import envs


def make(task="dmc_walker_walk", **kwargs):
    config = {"size": (64, 64), "action_repeat": 2, "time_limit": 20, "render_fast": True, **kwargs}
    return envs.make_env(task, config, seed=0)


def test_observation_and_action_spaces():
    env = make()
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["image"].std() > 0  # a real rendered frame, not a blank
    assert env.action_space.shape == (6,) and np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    obs, reward, terminated, truncated, _ = env.step(np.ones(6, np.float32))
    assert isinstance(reward, float) and not terminated


def test_time_limit_truncates_in_policy_steps():
    env = make(time_limit=5)
    env.reset(seed=0)
    flags = [env.step(np.zeros(6, np.float32))[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]


def test_action_normalisation_maps_onto_task_bounds():
    from envs import wrappers
    import gymnasium as gym

    class Recorder(gym.Env):
        observation_space = gym.spaces.Dict({"x": gym.spaces.Box(0, 1, (1,))})
        action_space = gym.spaces.Box(np.array([0.0, -2.0]), np.array([4.0, 2.0]))

        def step(self, action):
            self.last = action
            return {"x": np.zeros(1)}, 0.0, False, False, {}

    env = wrappers.NormalizeActions(Recorder())
    env.step(np.array([-1.0, 0.5]))
    assert np.allclose(env.unwrapped.last, [0.0, 1.0])
    env.step(np.array([1.0, 1.0]))
    assert np.allclose(env.unwrapped.last, [4.0, 2.0])


def test_same_seed_same_frames():
    a, b = make(), make()
    obs_a, _ = a.reset(seed=3)
    obs_b, _ = b.reset(seed=3)
    assert np.array_equal(obs_a["image"], obs_b["image"])


def test_proprio_keys_are_the_tasks_observations_as_float32_vectors():
    env = make("dmc_cartpole_swingup", proprio=True)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"image", "position", "velocity"}  # cartpole: position [3], velocity [2]
    assert obs["position"].shape == (3,) and obs["velocity"].shape == (2,)
    assert obs["position"].dtype == obs["velocity"].dtype == np.float32
    physics = env.unwrapped._env.physics
    np.testing.assert_allclose(obs["velocity"], physics.velocity(), rtol=1e-6)  # hinge and slider, at rest
    np.testing.assert_allclose(obs["position"][0], physics.named.data.qpos["slider"][0], rtol=1e-6)
    assert env.observation_space.contains(obs)


def test_without_render_image_a_proprio_env_never_renders_and_steps_the_same_physics(monkeypatch):
    rendered, plain = (
        make("dmc_cartpole_swingup", proprio=True),
        make("dmc_cartpole_swingup", proprio=True, render_image=False),
    )
    physics = plain.unwrapped._env.physics
    monkeypatch.setattr(physics, "render", lambda *a, **k: pytest.fail("rendered without render_image"))
    assert set(plain.observation_space.spaces) == {"position", "velocity"}
    obs_r, _ = rendered.reset(seed=4)
    obs_p, _ = plain.reset(seed=4)
    actions = np.random.default_rng(0).uniform(-1, 1, (6, 1)).astype(np.float32)
    for action in actions:
        assert set(obs_p) == {"position", "velocity"} and plain.observation_space.contains(obs_p)
        for key in obs_p:
            np.testing.assert_array_equal(obs_p[key], obs_r[key])
        (obs_r, reward_r, *_), (obs_p, reward_p, *_) = rendered.step(action), plain.step(action)
        assert reward_p == reward_r
    with pytest.raises(ValueError, match="observe nothing"):
        make("dmc_cartpole_swingup", render_image=False)


def test_runs_render_dmc_images_only_when_a_network_reads_them():
    import dreamer
    import tools

    def render_image(blocks, *extra):
        config = tools.load_config(blocks, ["--task", "dmc_walker_walk", *extra])
        return dreamer.env_config(config, dreamer.Schedule.from_config(config))["render_image"]

    assert render_image(["dmc_vision"]) is True
    assert render_image(["dmc_proprio"]) is False
    assert render_image(["dmc_vision", "cpu_bench"]) is False  # vectors only, no pixels read
    assert render_image(["dmc_proprio"], "--decoder.cnn_keys", "image") is True  # decoding pixels needs them
    config = tools.load_config(["dmc_proprio"], ["--task", "dmc_walker_walk"])
    assert dreamer.env_config(config, dreamer.Schedule.from_config(config), render_image=True)["render_image"]


def test_quadruped_renders_from_camera_2_and_others_from_camera_0():
    for task, camera in (("dmc_quadruped_walk", 2), ("dmc_walker_walk", 0)):
        env = make(task)
        obs, _ = env.reset(seed=0)
        physics = env.unwrapped._env.physics
        other = 0 if camera == 2 else 2 if physics.model.ncam > 2 else 1
        assert np.array_equal(obs["image"], physics.render(64, 64, camera_id=camera)), task
        assert not np.array_equal(obs["image"], physics.render(64, 64, camera_id=other)), task


def test_unknown_task_names_the_closest():
    with pytest.raises(envs.UnknownTaskError, match="dmc_walker_walk"):
        make("dmc_walker_wlak")
    with pytest.raises(envs.UnknownTaskError, match="suite"):
        make("atari_pong")


def test_missing_opengl_names_the_packages(monkeypatch):
    from envs import gl

    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(gl.ctypes.util, "find_library", lambda name: None)
    with pytest.raises(gl.HeadlessGLError, match="apt-get install libegl1"):
        gl.choose_mujoco_gl()


def test_user_mujoco_gl_is_respected(monkeypatch):
    from envs import gl

    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert gl.choose_mujoco_gl() == "osmesa"
