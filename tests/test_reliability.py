"""Faults a long run must survive: a second process on its logdir, a damaged checkpoint, a
non-finite update, an env that raises, a full disk. Tiny PushRight runs in this process."""

import errno
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import torch

import dreamer
import models
import tools
from tests import synthetic  # noqa: F401  (registers the envs)
from tests.test_training import PUSH_RIGHT, read_metrics

ROOT = pathlib.Path(__file__).resolve().parents[1]


def config(logdir, *extra, task="gym_tests.synthetic:PushRight-v0"):
    args = [
        *PUSH_RIGHT,
        "--task",
        task,
        "--logdir",
        str(logdir),
        "--prefill",
        "60",
        "--steps",
        "120",
        "--checkpoint_every",
        "40",
        "--log_every",
        "40",
        *extra,
    ]
    return tools.load_config(["tiny"], args)


def test_a_second_process_on_a_logdir_is_refused_and_a_dead_ones_lock_is_taken_over(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / "lock").write_text(f"{holder.pid}\n")
        with pytest.raises(tools.ConfigError, match=f"in use by process {holder.pid}"):
            dreamer.train(config(tmp_path))
    finally:
        holder.kill()
        holder.wait()
    dreamer.train(config(tmp_path))  # its process is gone: the lock is taken over
    assert not (tmp_path / "lock").exists()  # and released at the end
    assert torch.load(tmp_path / "checkpoint.pt", weights_only=False)["counters"]["step"] == 120


def test_a_damaged_checkpoint_falls_back_to_the_previous_one(tmp_path, capsys):
    dreamer.train(config(tmp_path))
    prev = dreamer.previous_checkpoint(tmp_path / "checkpoint.pt")
    assert prev.exists()
    prev_step = torch.load(prev, weights_only=False)["counters"]["step"]
    (tmp_path / "checkpoint.pt").write_bytes(b"garbage")
    counters = dreamer.train(config(tmp_path, "--steps", "160"))
    err = capsys.readouterr().err
    assert "cannot read" in err and f"from {prev.name}" in err and f"at step {prev_step}" in err
    assert counters["step"] == 160


def test_a_changed_model_key_names_the_keys_that_differ(tmp_path):
    dreamer.train(config(tmp_path))
    with pytest.raises(tools.ConfigError, match=r"differ from the run's config.yaml: dyn_deter: 32 -> 64"):
        dreamer.train(config(tmp_path, "--steps", "160", "--dyn_deter", "64"))


def test_a_non_finite_update_is_skipped_counted_and_never_checkpointed(tmp_path, monkeypatch):
    original = models.WorldModel.loss
    calls = {"n": 0}

    def sometimes_nan(self, data):
        loss, post, metrics = original(self, data)
        calls["n"] += 1
        return (loss * float("nan") if calls["n"] in (3, 4) else loss), post, metrics

    monkeypatch.setattr(models.WorldModel, "loss", sometimes_nan)
    before = {}
    original_update = dreamer.Dreamer.update

    def watch(self, batch):
        if calls["n"] == 2:
            before.update({k: v.clone() for k, v in self.world_model.state_dict().items()})
        metrics = original_update(self, batch)
        if calls["n"] == 4:  # two skipped updates: the world model is as it was after update 2
            for k, v in self.world_model.state_dict().items():
                assert torch.equal(v, before[k]), k
        return metrics

    monkeypatch.setattr(dreamer.Dreamer, "update", watch)
    counters = dreamer.train(config(tmp_path))
    assert counters["nonfinite_updates"] == 2 and calls["n"] > 4
    checkpoint = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert all(
        torch.isfinite(v).all()
        for v in checkpoint["agent"].values()
        if isinstance(v, torch.Tensor) and v.is_floating_point()
    )
    assert any(m.get("nonfinite_updates") == 2.0 for m in read_metrics(tmp_path))


def test_non_finite_updates_in_a_row_stop_the_run_in_one_line(tmp_path, monkeypatch, capsys):
    original = models.WorldModel.loss
    monkeypatch.setattr(
        models.WorldModel,
        "loss",
        lambda self, data: (lambda out: (out[0] * float("nan"), out[1], out[2]))(original(self, data)),
    )
    assert (
        dreamer.main(
            [
                "--configs",
                "tiny",
                *PUSH_RIGHT,
                "--logdir",
                str(tmp_path),
                "--prefill",
                "60",
                "--steps",
                "120",
                "--max_nonfinite_updates",
                "3",
            ]
        )
        == 1
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: 3 updates in a row had a non-finite loss")
    assert "Traceback" not in "\n".join(err)


def test_an_env_error_mid_episode_keeps_the_steps_and_the_run_goes_on(tmp_path, capsys):
    synthetic.FlakyPushRight.raised = False
    counters = dreamer.train(config(tmp_path, "--steps", "160", task="gym_tests.synthetic:FlakyPushRight-v0"))
    assert synthetic.FlakyPushRight.raised and counters["env_errors"] == 1 and counters["step"] == 160
    lengths = sorted(int(p.stem.rsplit("-", 1)[1]) for p in (tmp_path / "train_eps").glob("*.npz"))
    assert 30 in lengths  # the cut episode is on disk: its first observation and 29 steps
    cut = [p for p in (tmp_path / "train_eps").glob("*-30.npz")][0]
    with np.load(cut) as data:
        assert data["is_last"][-1] == 1.0 and data["is_first"][0] == 1.0
    assert "env step failed" in capsys.readouterr().err


def test_an_env_that_fails_every_reset_stops_the_run_in_one_line(tmp_path, capsys):
    assert (
        dreamer.main(
            [
                "--configs",
                "tiny",
                *PUSH_RIGHT,
                "--task",
                "gym_tests.synthetic:BrokenReset-v0",
                "--logdir",
                str(tmp_path),
            ]
        )
        == 1
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert "fails on every reset" in err[-1] and "BrokenReset" in err[-1]


def test_a_full_disk_keeps_the_previous_files_and_stops_in_one_line(tmp_path, monkeypatch, capsys):
    dreamer.train(config(tmp_path))
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.suffix == ".pt"}
    episodes = sorted((tmp_path / "train_eps").glob("*.npz"))
    assert "checkpoint.pt" in before and len(episodes) == 2  # something to keep: 120 steps, two episodes
    real_open = open

    def full_disk_open(path, mode="r", *args, **kwargs):
        name = pathlib.Path(path).name
        if "w" in mode and name.startswith(".") and not name.startswith(".config"):  # checkpoints, episodes
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr("builtins.open", full_disk_open)
    assert (
        dreamer.main(
            [
                "--configs",
                "tiny",
                *PUSH_RIGHT,
                "--logdir",
                str(tmp_path),
                "--prefill",
                "60",
                "--steps",
                "200",
                "--checkpoint_every",
                "40",
            ]
        )
        == 1
    )
    monkeypatch.undo()
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: disk full while writing") and "intact" in err[-1]
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.suffix == ".pt"} == before
    assert sorted((tmp_path / "train_eps").glob("*.npz")) == episodes
    assert not [p for p in tmp_path.rglob(".*tmp*")]  # no half-written temp files left


def test_a_full_disk_at_start_up_is_one_line_too(tmp_path, monkeypatch, capsys):
    real_open = open

    def full_disk_open(path, mode="r", *args, **kwargs):
        if "w" in mode and pathlib.Path(path).name.startswith("."):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr("builtins.open", full_disk_open)
    assert dreamer.main(["--configs", "tiny", *PUSH_RIGHT, "--logdir", str(tmp_path)]) == 1
    monkeypatch.undo()
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith("error: disk full while writing")


def test_checkpoint_rotation_keeps_the_current_file_present_and_stale_temp_files_go(tmp_path):
    path, prev = tmp_path / "checkpoint.pt", tmp_path / "checkpoint.prev.pt"
    tools.atomic_write_bytes(path, b"one", keep_previous=prev)
    tools.atomic_write_bytes(path, b"two", keep_previous=prev)
    assert path.read_bytes() == b"two" and prev.read_bytes() == b"one"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / f".checkpoint.pt.tmp{dead.pid}").write_bytes(b"half")  # a write a kill interrupted
    (tmp_path / f".checkpoint.pt.tmp{os.getpid()}").write_bytes(b"mine")  # this process's own: kept
    assert tools.remove_stale_temp_files(tmp_path) == 1
    assert (tmp_path / f".checkpoint.pt.tmp{os.getpid()}").exists()


def test_a_run_restarted_from_its_episodes_counts_env_steps(tmp_path):
    """An episode file holds the first observation and one entry per env step."""
    dreamer.train(config(tmp_path, "--steps", "100", "--checkpoint_every", "1000"))  # two 50-step episodes
    (tmp_path / "checkpoint.pt").unlink()
    dreamer.previous_checkpoint(tmp_path / "checkpoint.pt").unlink(missing_ok=True)
    counters = dreamer.train(config(tmp_path, "--steps", "100", "--checkpoint_every", "1000"))
    assert counters["step"] == 100 and counters["episodes"] == 2  # nothing more to do
