"""scripts/diagnose.py: the new-ground rule by hand, and the whole diagnosis on a tiny maze run."""

import csv
import json
import math
import pathlib
import sys

import numpy as np
import pytest
import torch

import dreamer
import tools

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1] / "scripts"))
import diagnose  # noqa: E402


def test_new_ground_is_a_rise_above_every_earlier_white_count():
    whites = [0, 4, 4, 3, 4, 6, 5, 7]  # 3 and 5: the agent's marker covers a visited cell
    maps = np.zeros((len(whites), 4, 4, 3), np.uint8)
    for t, count in enumerate(whites):
        maps[t].reshape(-1, 3)[:count] = 255
    maps[2, 3, 3] = (255, 0, 0)  # red agent pixels are not white
    assert diagnose.new_ground(maps).tolist() == [False, True, False, False, False, True, False, True]


@pytest.mark.slow
def test_diagnosis_of_a_tiny_maze_run(tmp_path):
    logdir = tmp_path / "maze_p0.4" / "plan" / "0"
    dreamer.train(
        tools.load_config(
            ["maze", "tiny"],
            [
                "--logdir",
                str(logdir),
                "--time_limit",
                "60",
                "--prefill",
                "60",
                "--log_every",
                "40",
                "--steps",
                "120",
                "--device",
                "cpu",
            ],
        )
    )
    out = tmp_path / "diag"
    code = diagnose.main(
        [str(logdir), "--out", str(out), "--episodes", "2", "--sequences", "3", "--length", "20", "--states", "3"]
    )
    assert code == 0
    rows = list(csv.DictReader(open(out / "diagnosis.csv")))
    assert [r["run"] for r in rows] == ["maze_p0.4/plan/0"]
    row = rows[0]
    for key in ("image", "map"):
        # frames in [0, 1]: errors below 1; the view changes as the agent moves, so repeating
        # the last observed frame is not exact (0 would mean a frame compared with itself)
        assert float(row[f"open_loop_mse_{key}"]) < 1.0 and float(row[f"reconstruction_mse_{key}"]) < 1.0
        assert 0.0 < float(row[f"repeat_last_mse_{key}"]) < 1.0
    assert (
        int(row["signal_steps_new"]) > 0 and int(row["signal_steps_new"]) + int(row["signal_steps_seen"]) == 2 * 60
    )  # 61 entries an episode, step 0 neither
    assert math.isfinite(float(row["signal_prior_entropy_new"]))
    # the candidates differ (in score and from the actor's mode), so the best one is above their mean
    assert float(row["cand_candidate_score_std"]) > 0 and float(row["cand_candidate_mode_distance"]) > 0
    assert float(row["cand_chosen_score"]) > float(row["cand_candidate_score"])
    for i in range(3):  # the actor's samples are bounded; a correlation is a correlation
        assert -1.0 <= float(row[f"cand_candidate_action_{i}"]) <= 1.0
        assert -2.0 <= float(row[f"cand_chosen_action_shift_{i}"]) <= 2.0
        assert -1.0 <= float(row[f"cand_score_action_corr_{i}"]) <= 1.0
    # the reward head's view of exploration: the recorded rewards of new-ground steps, from the
    # episodes on disk (each new-ground step marked map cells, so it earned exploration reward)
    _, _, episodes = dreamer.load_run(logdir)
    rewards = np.concatenate([e["reward"][diagnose.new_ground(e["map"])] for e in episodes[-2:]])
    assert int(row["reward_steps_new"]) == len(rewards) == int(row["signal_steps_new"])
    assert float(row["reward_reward_new"]) == pytest.approx(rewards.mean(), rel=1e-6)
    assert math.isfinite(float(row["reward_predicted_gap"])) and float(row["reward_abs_error_new"]) >= 0
    # the actor's view: a freshly trained actor's mode varies with what it sees and is not pinned
    for i in range(3):  # the maze's forward, strafe, turn
        assert -1.0 <= float(row[f"actor_mode_mean_{i}"]) <= 1.0 and float(row[f"actor_mode_spread_{i}"]) > 0
        assert float(row[f"actor_saturated_{i}"]) < 1.0 and 0.1 <= float(row[f"actor_std_{i}"]) <= 1.0
    result = json.loads((out / "diagnosis.json").read_text())["maze_p0.4/plan/0"]
    assert len(result["open_loop"]["image"]["model"]) == 20 - 5  # one error per imagined step
    assert (out / "open_loop_error.png").stat().st_size > 0 and (out / "entropy_new_vs_seen.png").exists()
    # the per-step entropies behind the box plot are saved, so a later --merge can redraw them
    signal = result["entropy_signal"]
    assert len(signal["_entropy_new"]) == int(row["signal_steps_new"])
    assert np.mean(signal["_entropy_new"]) == pytest.approx(signal["prior_entropy_new"], abs=1e-4)

    # --merge on another machine: a committed run whose logdir is gone (saved before the samples
    # were kept) stays in the table and the figures beside the one diagnosed again; without
    # --merge it is dropped
    saved = json.loads((out / "diagnosis.json").read_text())
    gone = json.loads(json.dumps(saved["maze_p0.4/plan/0"]))
    del gone["entropy_signal"]["_entropy_new"], gone["entropy_signal"]["_entropy_seen"]
    saved["maze_p0.4/dreamer/9"] = gone
    (out / "diagnosis.json").write_text(json.dumps(saved))
    args = [str(logdir), "--out", str(out), "--episodes", "2", "--sequences", "3", "--length", "20", "--states", "3"]
    assert diagnose.main([*args, "--merge"]) == 0
    assert [r["run"] for r in csv.DictReader(open(out / "diagnosis.csv"))] == [
        "maze_p0.4/plan/0",
        "maze_p0.4/dreamer/9",
    ]
    assert json.loads((out / "diagnosis.json").read_text())["maze_p0.4/dreamer/9"] == gone
    assert diagnose.main(args) == 0
    assert [r["run"] for r in csv.DictReader(open(out / "diagnosis.csv"))] == ["maze_p0.4/plan/0"]


def test_actor_signal_reads_a_pinned_actor_by_hand(tmp_path):
    """An actor whose output layer ignores its input: raw mean (3, -3, 0.1), raw std 0 in every state,
    so the mode is tanh of those everywhere (spread 0), two of three dimensions beyond 0.95, and the
    std (max - min) sigmoid(0 + 2) + min."""
    logdir = tmp_path / "run"
    dreamer.train(
        tools.load_config(
            ["maze", "tiny"],
            ["--logdir", str(logdir), "--time_limit", "40", "--prefill", "40", "--steps", "40", "--device", "cpu"],
        )
    )
    config, agent, episodes = dreamer.load_run(logdir)
    out = agent.behavior.actor.mlp.out
    with torch.no_grad():
        out.weight.zero_()
        out.bias.copy_(torch.tensor([3.0, -3.0, 0.1, 0.0, 0.0, 0.0]))
    signal = diagnose.actor_signal(agent, diagnose.filter_episodes(agent, episodes))
    std = (config.actor.max_std - config.actor.min_std) / (1 + math.exp(-2.0)) + config.actor.min_std
    for i, raw in enumerate((3.0, -3.0, 0.1)):
        assert signal[f"mode_mean_{i}"] == pytest.approx(math.tanh(raw), abs=1e-6)
        assert signal[f"mode_spread_{i}"] == pytest.approx(0.0, abs=1e-6)
        assert signal[f"saturated_{i}"] == (1.0 if abs(raw) > 1 else 0.0)
        assert signal[f"std_{i}"] == pytest.approx(std, abs=1e-6)


def test_action_preference_by_hand():
    # three candidates, two steps, two action dims. Dim 0's plan means are 0.5, 0.2, -0.1 (mean 0.2,
    # centred 0.3, 0, -0.3); the scores 1, 3, 2 (centred -1, 1, 0): correlation -0.3 / (sqrt(0.18)
    # sqrt(2)) = -0.5. Choosing candidate 0 shifts dim 0 by +0.3. Dim 1 is 0.7 everywhere: shift 0
    # and, being constant, correlation 0 (not nan)
    dim0 = torch.tensor([[1.0, 0.4, -0.2], [0.0, 0.0, 0.0]])  # [H, N]
    actions = torch.stack([dim0, torch.full((2, 3), 0.7)], -1)  # [H, N, A]
    out = diagnose.action_preference(actions, torch.tensor([1.0, 3.0, 2.0]), best=0)
    assert out["candidate_action_0"] == pytest.approx(0.2) and out["candidate_action_1"] == pytest.approx(0.7)
    assert out["chosen_action_shift_0"] == pytest.approx(0.3) and out["chosen_action_shift_1"] == pytest.approx(0.0)
    assert out["score_action_corr_0"] == pytest.approx(-0.5) and out["score_action_corr_1"] == 0.0


def test_a_directory_that_is_not_a_run_is_a_clear_error(tmp_path, capsys):
    assert diagnose.main([str(tmp_path), "--out", str(tmp_path / "out")]) == 1
    assert "no config.yaml" in capsys.readouterr().err


def test_a_run_is_named_after_the_path_given_not_where_a_symlink_points(tmp_path):
    target = tmp_path / "sizing" / "s6_score_at_draw"
    target.mkdir(parents=True)
    link = tmp_path / "maze_p0.4" / "dreamer" / "0"
    link.parent.mkdir(parents=True)
    link.symlink_to(target, target_is_directory=True)
    assert diagnose.run_name(link) == "maze_p0.4/dreamer/0"
    assert diagnose.run_name(pathlib.Path(str(link) + "/")) == "maze_p0.4/dreamer/0"
    assert diagnose.run_name(link / ".." / "0") == "maze_p0.4/dreamer/0"
