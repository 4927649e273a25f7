"""scripts/diagnose.py: the new-ground rule by hand, and the whole diagnosis on a tiny maze run."""

import csv
import json
import math
import sys

import numpy as np
import pytest

import dreamer
import tools

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1] / "scripts"))
import diagnose  # noqa: E402


def test_new_ground_is_a_rise_above_every_earlier_white_count():
    whites = [0, 4, 4, 3, 4, 6, 5, 7]          # 3 and 5: the agent's marker covers a visited cell
    maps = np.zeros((len(whites), 4, 4, 3), np.uint8)
    for t, count in enumerate(whites):
        maps[t].reshape(-1, 3)[:count] = 255
    maps[2, 3, 3] = (255, 0, 0)                 # red agent pixels are not white
    assert diagnose.new_ground(maps).tolist() == [False, True, False, False, False, True, False, True]


@pytest.mark.slow
def test_diagnosis_of_a_tiny_maze_run(tmp_path):
    logdir = tmp_path / "maze_p0.4" / "plan" / "0"
    dreamer.train(tools.load_config(["maze", "tiny"], [
        "--logdir", str(logdir), "--time_limit", "60", "--prefill", "60", "--log_every", "40",
        "--steps", "120", "--device", "cpu"]))
    out = tmp_path / "diag"
    code = diagnose.main([str(logdir), "--out", str(out), "--episodes", "2", "--sequences", "3", "--length", "20",
                          "--states", "3"])
    assert code == 0
    rows = list(csv.DictReader(open(out / "diagnosis.csv")))
    assert [r["run"] for r in rows] == ["maze_p0.4/plan/0"]
    row = rows[0]
    for key in ("image", "map"):
        # frames in [0, 1]: errors below 1; the view changes as the agent moves, so repeating
        # the last observed frame is not exact (0 would mean a frame compared with itself)
        assert float(row[f"open_loop_mse_{key}"]) < 1.0 and float(row[f"reconstruction_mse_{key}"]) < 1.0
        assert 0.0 < float(row[f"repeat_last_mse_{key}"]) < 1.0
    assert int(row["signal_steps_new"]) > 0 and int(row["signal_steps_new"]) + int(row["signal_steps_seen"]) == 2 * 60   # 61 entries an episode, step 0 neither
    assert math.isfinite(float(row["signal_prior_entropy_new"]))
    # the candidates differ (in score and from the actor's mode), so the best one is above their mean
    assert float(row["cand_candidate_score_std"]) > 0 and float(row["cand_candidate_mode_distance"]) > 0
    assert float(row["cand_chosen_score"]) > float(row["cand_candidate_score"])
    # the reward head's view of exploration: the recorded rewards of new-ground steps, from the
    # episodes on disk (each new-ground step marked map cells, so it earned exploration reward)
    _, _, episodes = dreamer.load_run(logdir)
    rewards = np.concatenate([e["reward"][diagnose.new_ground(e["map"])] for e in episodes[-2:]])
    assert int(row["reward_steps_new"]) == len(rewards) == int(row["signal_steps_new"])
    assert float(row["reward_reward_new"]) == pytest.approx(rewards.mean(), rel=1e-6)
    assert math.isfinite(float(row["reward_predicted_gap"])) and float(row["reward_abs_error_new"]) >= 0
    result = json.loads((out / "diagnosis.json").read_text())["maze_p0.4/plan/0"]
    assert len(result["open_loop"]["image"]["model"]) == 20 - 5      # one error per imagined step
    assert (out / "open_loop_error.png").stat().st_size > 0 and (out / "entropy_new_vs_seen.png").exists()


def test_a_directory_that_is_not_a_run_is_a_clear_error(tmp_path, capsys):
    assert diagnose.main([str(tmp_path), "--out", str(tmp_path / "out")]) == 1
    assert "no config.yaml" in capsys.readouterr().err
