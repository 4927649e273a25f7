"""bsuite's Deep Sea through envs/bsuite_suite.py, on the real bsuite environment: what the task
is known to be (one-hot cell, N steps, the scripted optimum's return, a random walk's odds), bad
names, bsuite's own CSV log across a resume, and a tiny run of each method."""

import json
import math
import pathlib

import numpy as np
import pytest

pytest.importorskip("bsuite")

import envs  # noqa: E402
import tools  # noqa: E402
from envs import bsuite_suite  # noqa: E402


def make(task, csv_dir=None, seed=0):
    return envs.make_env(
        task, {"size": [64, 64], "action_repeat": 1, "time_limit": None, "bsuite_csv_dir": csv_dir}, seed=seed
    )


def right_action(env) -> int:
    """The action that moves right from the agent's cell (bsuite's own, randomised per cell)."""
    raw = env.unwrapped.raw
    return int(raw._action_mapping[raw._row, raw._column])


def one_hot(index: int) -> np.ndarray:
    return np.eye(2, dtype=np.float32)[index]


@pytest.mark.parametrize("task, size", [("bsuite_deep_sea_4", 4), ("bsuite_deep_sea/0", 10)])
def test_observation_is_the_one_hot_of_the_agents_cell_and_an_episode_lasts_n_steps(task, size):
    env = make(task)
    assert env.observation_space["vector"].shape == (size * size,) and env.action_space.shape == (2,)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for t in range(size):
        raw = env.unwrapped.raw
        assert obs["vector"].sum() == 1.0 and obs["vector"].argmax() == raw._row * size + raw._column
        assert raw._row == t and raw._column <= t  # falls one row a step
        obs, _, terminated, truncated, info = env.step(one_hot(int(rng.integers(2))))
        assert terminated == (t == size - 1) and not truncated
    assert "bsuite_total_bad_episodes" in info["episode_log"]


def test_the_scripted_optimum_earns_bsuites_value_and_always_finds_the_treasure():
    env = make("bsuite_deep_sea_6")
    for episode in range(5):
        env.reset(seed=episode)
        rewards = []
        done = False
        while not done:
            _, reward, terminated, truncated, _ = env.step(one_hot(right_action(env)))
            rewards.append(reward)
            done = terminated or truncated
        assert sum(rewards) == pytest.approx(1.0 - 0.01) and rewards[-1] == pytest.approx(1.0 - 0.01 / 6)
        assert len(rewards) == 6


def test_a_uniform_random_policy_finds_the_treasure_in_about_two_to_the_minus_n_of_episodes():
    env = make("bsuite_deep_sea_4")
    rng = np.random.default_rng(0)
    episodes, found = 4000, 0
    for _ in range(episodes):
        env.reset()
        done, total = False, 0.0
        while not done:
            _, reward, terminated, truncated, _ = env.step(one_hot(int(rng.integers(2))))
            total += reward
            done = terminated or truncated
        found += total > 0.5
    rate = found / episodes
    assert 0.04 < rate < 0.09  # 2^-4 = 0.0625; the binomial std over 4000 is 0.004


@pytest.mark.parametrize(
    "task, words",
    [
        ("bsuite_deep_sea/99", "deep_sea has ids deep_sea/0 .. deep_sea/20"),
        ("bsuite_deep_sae/0", "closest: deep_sea"),
        ("bsuite_deep_sea_x", "positive integer size"),
        ("bsuite_nonsense", "experiment one of"),
    ],
)
def test_a_bad_id_or_size_is_one_line_naming_what_exists(task, words):
    with pytest.raises(envs.UnknownTaskError) as error:
        make(task)
    assert words in str(error.value) and "\n" not in str(error.value)


def test_a_direct_size_logs_under_its_sweep_id_when_it_has_one():
    assert bsuite_suite.resolve("deep_sea_10")[2] == "deep_sea/0"
    assert bsuite_suite.resolve("deep_sea_14")[2] == "deep_sea/2"
    assert bsuite_suite.resolve("deep_sea_6")[2] == "deep_sea/size6"


def test_bsuites_csv_log_is_read_by_its_own_loader_and_survives_a_resume(tmp_path):
    from bsuite.logging import csv_load

    def episodes(env, count):
        for _ in range(count):
            env.reset()
            done = False
            while not done:
                _, _, terminated, truncated, _ = env.step(one_hot(0))
                done = terminated or truncated

    env = make("bsuite_deep_sea/0", csv_dir=tmp_path)
    episodes(env, 3)
    state = env.unwrapped.state_dict()
    episodes(env, 2)  # written, then "lost" with a kill
    resumed = make("bsuite_deep_sea/0", csv_dir=tmp_path)
    resumed.unwrapped.load_state_dict(json.loads(json.dumps(state)))
    episodes(resumed, 2)
    frame, _ = csv_load.load_bsuite(str(tmp_path))
    assert list(frame["episode"]) == [1, 2, 3, 4, 5]  # bsuite logs these episodes (then 6, 7, 8, 9, 10, 12, ...)
    assert list(frame["steps"]) == [10, 20, 30, 40, 50] and set(frame["bsuite_id"]) == {"deep_sea/0"}


@pytest.mark.slow
@pytest.mark.parametrize("blocks", [["no_plan"], [], ["no_plan", "plan2explore"], ["plan_continue"]])
def test_a_tiny_run_of_each_method_trains_and_resumes_on_deep_sea(tmp_path, blocks):
    import dreamer

    args = [
        "--task",
        "bsuite_deep_sea_4",
        "--logdir",
        str(tmp_path),
        "--prefill",
        "40",
        "--log_every",
        "20",
        "--eval_every",
        "1e9",
    ]
    dreamer.train(tools.load_config(["deep_sea", "tiny", *blocks], [*args, "--steps", "80"]))
    dreamer.train(tools.load_config(["deep_sea", "tiny", *blocks], [*args, "--steps", "120"]))
    log = (tmp_path / "metrics.jsonl").read_text().splitlines()
    steps = [json.loads(line)["step"] for line in log if "model_loss" in line]
    assert steps and max(steps) >= 100
    assert len(list((tmp_path / "train_eps").glob("*.npz"))) == 30  # 120 steps of 4-step episodes
    frame = __import__("pandas").read_csv(next((tmp_path / "bsuite").glob("*.csv")))
    assert frame["episode"].is_monotonic_increasing and frame["episode"].iloc[-1] >= 20


# ------------------------------------------------------------------ scripts/studies/deep_sea.py


def study_module():
    import importlib.util

    path = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "studies" / "deep_sea.py"
    spec = importlib.util.spec_from_file_location("deep_sea_study", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def recorded_episode(env, actions):
    """An episode as the replay stores it: the action at step t is the one that led to obs t."""
    obs, _ = env.reset()
    vectors, stored = [obs["vector"]], [np.zeros(2, np.float32)]
    for action in actions:
        obs, *_ = env.step(one_hot(action))
        vectors.append(obs["vector"])
        stored.append(one_hot(action))
    return {"vector": np.stack(vectors), "action": np.stack(stored)}


def test_the_studys_grid_bookkeeping_follows_the_real_environment():
    ds = study_module()
    env = make("bsuite_deep_sea_6")
    raw = env.unwrapped.raw
    rng = np.random.default_rng(1)
    episodes = [recorded_episode(env, rng.integers(0, 2, 6)) for _ in range(20)]
    counts = ds.visit_counts(episodes, 6)
    assert counts.sum() == 20 * 6 and counts[0, 0] == 20 and (counts[~ds.reachable(6)] == 0).all()
    taken = ds.transitions_taken(episodes, 6)
    for episode in episodes:  # every step's (cell, action) and where the env took it
        where = ds.cells(episode["vector"])
        assert where[-1] == ds.PAST_END
        for t in range(6):
            row, column = divmod(int(where[t]), 6)
            action = int(episode["action"][t + 1].argmax())
            assert taken[row, column, action]
            assert ds.next_cell(6, raw._action_mapping, row, column, action) == where[t + 1]
    assert taken.sum() < 2 * ds.reachable(6).sum()  # 20 random episodes leave transitions unseen


def test_bsuites_solved_episode_is_the_first_with_under_90_percent_bad_episodes():
    ds = study_module()
    rows = [
        {"episode": e, "total_bad_episodes": bad, "denoised_return": found}
        for e, bad, found in [(1, 1, 0), (2, 2, 0), (3, 2, 1), (4, 3, 1), (5, 3, 2), (10, 8, 2)]
    ]
    out = ds.bsuite_solution(rows)
    # bad shares 1, 1, 0.67, ...: episode 3 is the first below 0.9; the first treasure is episode 3 too
    assert out["solved_episode"] == 3 and out["first_treasure"] == 3 and out["treasures"] == 2
    assert out["episodes"] == 10 and out["bad_share_final"] == pytest.approx(0.8)
    never = ds.bsuite_solution([{"episode": e, "total_bad_episodes": e, "denoised_return": 0} for e in (1, 2)])
    assert never["solved_episode"] is None and never["first_treasure"] is None


@pytest.mark.slow
def test_the_study_reads_a_tiny_planner_run(tmp_path):
    import dreamer

    ds = study_module()
    run = tmp_path / "run"
    dreamer.train(
        tools.load_config(
            ["deep_sea", "tiny"],
            [
                "--task",
                "bsuite_deep_sea_4",
                "--logdir",
                str(run),
                "--prefill",
                "40",
                "--steps",
                "80",
                "--log_every",
                "40",
            ],
        )
    )
    assert ds.main([str(run), "--out", str(tmp_path / "out"), "--episodes", "10"]) == 0
    result = json.loads((tmp_path / "out" / "deep_sea.json").read_text())[0]
    assert result["size"] == 4 and result["episodes"] == 20 and result["use_plan"]
    assert np.asarray(result["visits"]).sum() == 80  # every step of the 20 episodes, in its cell
    assert 0 < result["cells_visited"] <= 1 and 0 <= result["next_cell"]["one_step"] <= 1
    seen, unseen = result["entropy"]["transitions_seen"], result["entropy"]["transitions_unseen"]
    # both actions from every visited cell, and each visited cell had one of them taken there
    assert (seen + unseen) % 2 == 0 and seen >= (seen + unseen) // 2 > 0
    assert (
        (tmp_path / "out" / "heatmaps_visits.png").stat().st_size > 0
        and (tmp_path / "out" / "treasures.png").exists()
        and (tmp_path / "out" / "deep_sea.csv").exists()
    )
    probe = result["planner"]  # both scores on the same candidates: plain sum and continue-weighted
    assert probe["calls"] > 0 and probe["steer"] is not None and probe["steer_continue"] is not None
    assert abs(probe["steer"]) <= math.log1p(80) and abs(probe["steer_continue"]) <= math.log1p(80)
