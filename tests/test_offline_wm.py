"""scripts/offline_wm.py: the world model alone on a fixed replay, evaluated on episodes it never saw."""

import json
import pathlib
import re
import sys
from types import SimpleNamespace

import numpy as np
import pytest

import dreamer
import tools

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "scripts"))
import offline_wm  # noqa: E402


def episode(length: int, marker: float) -> dict[str, np.ndarray]:
    return {"reward": np.full(length, marker, np.float32)}


def test_the_newest_episodes_are_held_out_and_never_trained_on():
    episodes = [episode(70, float(i)) for i in range(5)]
    train, held = offline_wm.split_episodes(episodes, holdout=2, length=64, batch_length=32)
    assert [e["reward"][0] for e in train] == [0.0, 1.0, 2.0]
    assert [e["reward"][0] for e in held] == [3.0, 4.0]
    replay = offline_wm.fill_replay(train)
    assert len(replay) == 3 * 70  # every training step, whole, none dropped by the ring
    seen = np.unique(replay.sample(4000, 1, np.random.default_rng(0))["reward"])
    assert seen.tolist() == [0.0, 1.0, 2.0]  # no step of a held-out episode is ever sampled


@pytest.mark.parametrize(
    "holdout, length, batch_length, why",
    [
        (0, 64, 32, "--holdout 0 needs 1..4"),
        (5, 64, 32, "--holdout 5 needs 1..4"),
        (2, 71, 32, "no held-out episode holds 71 steps"),
        (4, 64, 71, "fewer than batch_length \\(71\\) steps"),
    ],
)
def test_a_split_that_cannot_work_names_the_flag_to_change(holdout, length, batch_length, why):
    with pytest.raises(tools.ConfigError, match=why):
        offline_wm.split_episodes([episode(70, 0.0) for _ in range(5)], holdout, length, batch_length)


@pytest.mark.parametrize(
    "flags, why",
    [
        (["--context", "64"], "--context \\(64\\) must lie in 1..63"),
        (["--eval-updates", "0"], "must be positive"),
        (["--replay", "/nonexistent/train_eps"], "is not a directory"),
    ],
)
def test_bad_flags_exit_2_with_one_line_naming_them(tmp_path, capsys, flags, why):
    argv = ["--replay", str(tmp_path), "--out", str(tmp_path / "wm.jsonl"), *flags]
    assert offline_wm.main(argv) == 2
    assert re.search(why, capsys.readouterr().err)


@pytest.mark.slow
def test_the_world_model_alone_learns_to_reconstruct_held_out_frames(tmp_path):
    logdir = tmp_path / "run"  # five random-policy episodes of the tiny maze: prefill only
    dreamer.train(
        tools.load_config(
            ["maze", "tiny"],
            ["--logdir", str(logdir), "--time_limit", "60", "--prefill", "300", "--steps", "300", "--device", "cpu"],
        )
    )
    out = tmp_path / "wm.jsonl"
    flags = [
        "--out",
        str(out),
        "--holdout",
        "1",
        "--windows",
        "3",
        "--length",
        "20",
        "--configs",
        "maze",
        "tiny",
        "--time_limit",
        "60",
        "--batch_size",
        "4",
        "--batch_length",
        "16",
        "--device",
        "cpu",
    ]
    assert (
        offline_wm.main(["--replay", str(logdir / "train_eps"), "--updates", "60", "--eval-updates", "30", *flags]) == 0
    )
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["update"] for r in rows] == [0, 30, 60]
    assert rows[0]["seconds"] == 0 and 0 < rows[1]["seconds"] < rows[2]["seconds"]
    assert "model_loss" not in rows[0] and rows[2]["model_loss"] < rows[1]["model_loss"]
    assert rows[2]["nonfinite_updates"] == 0 and {"kl", "heldout_kl", "image_loss", "map_loss"} <= rows[2].keys()
    for key in ("image", "map"):
        # the repeat-last baseline is the held-out frames' own: the same windows at every evaluation
        assert rows[0][f"{key}_repeat_last"] == rows[2][f"{key}_repeat_last"] > 0
        # an untrained decoder draws grey; 60 updates learn the frames' colours (seeded: 0.136 -> 0.107
        # for the image, 0.386 -> 0.337 for the map)
        assert rows[2][f"{key}_reconstruction"] < 0.92 * rows[0][f"{key}_reconstruction"]
    # a replay directory without episodes is a clear error, exit 2
    (tmp_path / "empty").mkdir()
    assert offline_wm.main(["--replay", str(tmp_path / "empty"), *flags]) == 2


def test_episodes_without_a_key_the_config_observes_name_the_key_and_the_fix():
    space = SimpleNamespace(spaces={"image": None, "map": None})
    offline_wm.check_keys([{"image": 0, "map": 0, "reward": 0}], space, ["maze"])  # fits: no error
    with pytest.raises(
        tools.ConfigError, match="the episodes hold no map, which --configs maze observes; pass the configs"
    ):
        offline_wm.check_keys([{"image": 0, "reward": 0}], space, ["maze"])
