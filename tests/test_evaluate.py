"""scripts/evaluate.py on a finished tiny run: the returns it prints, its JSON, its GIF, its errors."""

import json
import pathlib
import sys

import numpy as np
import pytest
from PIL import Image

import dreamer
import tools
from tests import synthetic  # noqa: F401  (registers TinyCamera-v0)

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import evaluate  # noqa: E402

CAMERA = [
    "--task",
    "gym_tests.synthetic:TinyCamera-v0",
    "--size",
    "[16, 16]",
    "--action_repeat",
    "1",
    "--actor.dist",
    "onehot",
    "--actor.std",
    "none",
    "--prefill",
    "20",
    "--steps",
    "60",
]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    logdir = tmp_path_factory.mktemp("camera")
    dreamer.train(tools.load_config(["tiny"], [*CAMERA, "--logdir", str(logdir)]))
    return logdir


def test_prints_statistics_and_writes_json_and_a_gif(run, tmp_path, capsys):
    out, gif = tmp_path / "eval.json", tmp_path / "first.gif"
    assert (
        evaluate.main(["--logdir", str(run), "--episodes", "3", "--seed", "7", "--video", str(gif), "--out", str(out)])
        == 0
    )
    printed = capsys.readouterr().out
    result = json.loads(out.read_text())
    returns = [e["return"] for e in result["per_episode"]]
    # TinyCamera: 5 steps, reward = the action index (0 or 1) -> a return in {0, ..., 5}
    assert len(returns) == 3 and all(r in range(6) for r in returns)
    assert [e["length"] for e in result["per_episode"]] == [5.0, 5.0, 5.0]
    assert result["summary"]["return"]["mean"] == pytest.approx(np.mean(returns))
    assert result["summary"]["return"]["max"] == max(returns) and result["summary"]["return"]["min"] == min(returns)
    assert result["seed"] == 7 and result["policy"] == "greedy actor"
    assert "env seeds 7..9" in printed and f"mean {np.mean(returns):10.3f}" in printed
    with Image.open(gif) as image:  # the first observation and one per step, 16x16 scaled up 16x (nearest)
        assert image.n_frames == 6 and image.size == (256, 256)
        image.seek(1)
        frame = np.asarray(image.convert("RGB"))
        assert (frame[::16, ::16].repeat(16, 0).repeat(16, 1) == frame).all()  # blocks of one colour


@pytest.mark.slow
def test_a_task_without_image_observations_gets_the_video_its_env_renders(tmp_path, capsys):
    logdir = tmp_path / "pendulum"
    assert (
        dreamer.main(
            [
                "--configs",
                "tiny",
                "--task",
                "gym_Pendulum-v1",
                "--steps",
                "200",
                "--prefill",
                "100",
                "--logdir",
                str(logdir),
            ]
        )
        == 0
    )
    gif = tmp_path / "pendulum.gif"
    assert evaluate.main(["--logdir", str(logdir), "--episodes", "1", "--video", str(gif)]) == 0
    with Image.open(gif) as image:  # gymnasium's 500x500 rgb_array frames: the reset and 100 steps (repeat 2)
        assert image.n_frames == 101 and image.size == (500, 500)
    bsuite = tmp_path / "deep_sea"
    pytest.importorskip("bsuite")
    assert (
        dreamer.main(
            [
                "--configs",
                "deep_sea",
                "tiny",
                "--task",
                "bsuite_deep_sea_4",
                "--steps",
                "40",
                "--prefill",
                "20",
                "--logdir",
                str(bsuite),
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert evaluate.main(["--logdir", str(bsuite), "--episodes", "1", "--video", str(tmp_path / "x.gif")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "observes no image" in err


def test_plan_uses_the_planner_and_a_no_plan_run_says_it_cannot(run, tmp_path, capsys):
    assert evaluate.main(["--logdir", str(run), "--episodes", "1", "--plan", "--out", str(tmp_path / "p.json")]) == 0
    result = json.loads((tmp_path / "p.json").read_text())
    assert result["policy"] == "planner" and result["per_episode"][0]["plan_replans"] >= 1
    no_plan = tmp_path / "no_plan"
    dreamer.train(tools.load_config(["tiny"], [*CAMERA, "--use_plan", "False", "--logdir", str(no_plan)]))
    capsys.readouterr()
    assert evaluate.main(["--logdir", str(no_plan), "--plan"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "trained without the planner" in err
    # --mpc needs no meta-head: on base Dreamer's weights and on a planner run's, a plan at every step
    for logdir in (no_plan, run):
        assert (
            evaluate.main(["--logdir", str(logdir), "--episodes", "2", "--mpc", "--out", str(tmp_path / "m.json")]) == 0
        )
        result = json.loads((tmp_path / "m.json").read_text())
        assert result["policy"] == "planner replanning every step" and result["plan_precision"] == 32
        assert [e["plan_replans"] for e in result["per_episode"]] == [5.0, 5.0]  # TinyCamera: 5 steps


def test_sample_draws_from_the_actor_reproducibly_and_excludes_plan(run, tmp_path):
    def per_episode(*flags):
        out = tmp_path / "e.json"
        assert evaluate.main(["--logdir", str(run), "--episodes", "10", "--seed", "3", "--out", str(out), *flags]) == 0
        result = json.loads(out.read_text())
        return result["policy"], [e["return"] for e in result["per_episode"]]

    policy, sampled = per_episode("--sample")
    assert policy == "sampled actor" and per_episode("--sample")[1] == sampled  # the same draws again
    # a 60-step actor is far from deterministic: 50 draws that all equal its mode would be ~2^-50
    assert per_episode()[1] != sampled
    with pytest.raises(SystemExit):
        evaluate.main(["--logdir", str(run), "--sample", "--plan"])


def test_a_missing_or_damaged_checkpoint_gets_one_line(run, tmp_path, capsys):
    assert evaluate.main(["--logdir", str(tmp_path)]) == 2
    assert (
        capsys.readouterr().err.strip()
        == f"error: {tmp_path} has no config.yaml: is it a run directory (runs/.../<seed>)?"
    )
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    (damaged / "config.yaml").write_bytes((run / "config.yaml").read_bytes())
    (damaged / "checkpoint.pt").write_bytes(b"not a checkpoint")
    assert evaluate.main(["--logdir", str(damaged)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: no readable checkpoint in") and len([e for e in err if "error" in e]) == 1
