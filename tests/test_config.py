"""Config merge order, command-line overrides and the errors a user sees."""

import os
import pathlib
import re
import subprocess
import sys

import pytest

import dreamer
import tools


def test_defaults_hold_paper_values():
    c = tools.load_config()
    assert (c.dyn_deter, c.dyn_stoch, c.dyn_discrete, c.units) == (512, 32, 32, 512)
    assert (c.dyn_scale, c.rep_scale, c.kl_free, c.unimix_ratio) == (0.5, 0.1, 1.0, 0.01)
    assert (c.imag_horizon, c.discount, c.discount_lambda) == (15, 0.997, 0.95)
    assert c.actor.entropy == 3e-4 and c.device == "auto" and c.steps == 1e6
    assert "Q" not in c


def test_blocks_merge_in_order_then_command_line():
    c = tools.load_config(["dmc_vision", "tiny"], ["--actor.lr", "3e-5", "--encoder.cnn_depth", "8", "--steps", "300"])
    assert c.dyn_deter == 32  # tiny over defaults
    assert c.action_repeat == 2  # from dmc_vision, untouched by tiny
    assert c.actor.lr == 3e-5 and c.actor.layers == 1 and c.actor.dist == "normal"  # nested merge keeps siblings
    assert c.encoder.cnn_depth == 8 and c.encoder.cnn_keys == "image"
    assert c.steps == 300.0 and isinstance(c.steps, float)
    assert tools.load_config(["tiny", "dmc_vision"]).steps == 1e6  # later block wins


def test_values_are_typed():
    c = tools.load_config([], ["--batch_size", "1e1", "--compile", "False", "--size", "[32, 32]", "--logdir", "x"])
    assert c.batch_size == 10 and isinstance(c.batch_size, int)
    assert c.compile is False and c.size == [32, 32] and c.logdir == "x"


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--actr.lr", "1"], "actor.lr"),
        (["--dyn_detr", "3"], "dyn_deter"),
        (["--batch_size", "abc"], "expected int"),
        (["--batch_size", "2.5"], "expected int"),
        (["--compile", "3"], "expected bool"),
        (["--actor.lr", "fast"], "expected float"),
        (["--steps"], "no value"),
        (
            ["--plan_precision", "8"],
            "plan_precision' got 8; allowed: auto (bf16 where native and faster), 16 (bfloat16 autocast) or 32 (fp32)",
        ),
    ],
)
def test_errors_name_the_key(argv, fragment):
    with pytest.raises(tools.ConfigError, match=re.escape(fragment)):
        tools.load_config([], argv)


def test_unknown_block():
    with pytest.raises(tools.ConfigError, match="dmc_vision"):
        tools.load_config(["dmc_visoin"])


def test_config_is_read_only():
    c = tools.load_config()
    with pytest.raises(AttributeError):
        c.steps = 3


def test_schedule_converts_frames_once():
    c = tools.load_config(["dmc_vision"], ["--steps", "1000", "--eval_every", "100", "--time_limit", "1000"])
    s = dreamer.Schedule.from_config(c)
    assert (s.total_steps, s.eval_every, s.time_limit, s.prefill) == (500, 50, 500, 2500)
    assert s.updates_per_step == 512 / (16 * 64)


def test_cli_error_is_one_line_without_traceback():
    result = subprocess.run(
        [sys.executable, "dreamer.py", "--configs", "dmc_vision", "--actr.lr", "1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode != 0
    lines = [line for line in result.stderr.strip().splitlines() if line]
    assert len(lines) == 1 and "actor.lr" in lines[0] and "Traceback" not in result.stderr


def test_written_config_reloads(tmp_path):
    c = tools.load_config(["tiny"], ["--seed", "3"])
    tools.save_config(c, tmp_path / "config.yaml")
    assert tools.read_blocks(tmp_path / "config.yaml")["seed"] == 3


def test_deterministic_run_sets_the_cublas_workspace_before_cuda_work(monkeypatch):
    """PyTorch raises at the first CUDA matmul under deterministic algorithms without it."""
    import torch

    monkeypatch.delenv("CUBLAS_WORKSPACE_CONFIG", raising=False)
    try:
        tools.set_deterministic(True)
        assert torch.are_deterministic_algorithms_enabled()
        assert os.environ["CUBLAS_WORKSPACE_CONFIG"] == ":4096:8"
        monkeypatch.setenv("CUBLAS_WORKSPACE_CONFIG", ":16:8")  # a user's own value is kept
        tools.set_deterministic(True)
        assert os.environ["CUBLAS_WORKSPACE_CONFIG"] == ":16:8"
    finally:
        tools.set_deterministic(False)
    assert not torch.are_deterministic_algorithms_enabled()


@pytest.mark.parametrize(
    "args, key, allowed",
    [
        (["--action_repeat", "0"], "action_repeat", "integer >= 1"),
        (["--steps", "-5"], "steps", "> 0"),
        (["--encoder.cnn_keys", "["], "encoder.cnn_keys", "regular expression"),
        (["--batch_length", "1"], "batch_length", ">= 2"),
        (["--discount", "1.5"], "discount", "[0, 1]"),
        (["--unimix_ratio", "-0.1"], "unimix_ratio", "[0, 1]"),
        (["--discount_lambda", "2"], "discount_lambda", "[0, 1]"),
        (["--size", "[64, 0]"], "size", "two positive integers"),
        (["--size", "[64]"], "size", "two positive integers"),
        (["--plan_choices", "0"], "plan_choices", ">= 1"),
        (["--dataset_size", "0"], "dataset_size", ">= 1"),
        (["--imag_gradient", "both_ways"], "imag_gradient", "dynamics, reinforce, both"),
        (["--actor.lr", "-1e-4"], "actor.lr", ">= 0 (0 = the actor never learns)"),  # 0 is the learning test's control
    ],
)
def test_out_of_range_values_are_one_line_errors_naming_key_value_and_range(args, key, allowed):
    with pytest.raises(tools.ConfigError) as error:
        tools.load_config([], args)
    message = str(error.value)
    assert f"config key '{key}'" in message and allowed in message and "\n" not in message


def test_a_logdir_that_is_a_file_is_refused_and_bad_values_exit_2_without_a_traceback(tmp_path, capsys):
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("x")
    assert dreamer.main(["--configs", "tiny", "--logdir", str(not_a_dir)]) == 2
    err = capsys.readouterr().err
    assert "config key 'logdir'" in err and "a directory" in err and "Traceback" not in err
    for args in (["--action_repeat", "0"], ["--steps", "-5"], ["--encoder.cnn_keys", "["]):
        assert dreamer.main(["--configs", "tiny", *args, "--logdir", str(tmp_path / "run")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and args[0][2:] in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()  # nothing was started
    tools.load_config(["tiny"], ["--logdir", str(tmp_path)])  # an existing directory is fine (it resumes)


def test_keep_freed_memory_reuses_freed_tensors_instead_of_faulting_them_in_again():
    """Thirty cycles of allocating and freeing a 64 MB and a 16 MB tensor: with glibc's defaults each
    cycle maps them afresh and faults every page in (~20k faults a cycle, ~600k in all); after
    tools.keep_freed_memory all but a few cycles reuse pages the process already has (20k-49k in
    all over repeated runs here)."""
    script = (
        "import resource, sys, torch, tools\n"
        "if sys.argv[1] == 'on': assert tools.keep_freed_memory()\n"
        "x = torch.ones(16 * 2**20); del x\n"
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt\n"
        "for _ in range(30):\n"
        "    x = torch.ones(16 * 2**20); y = torch.ones(4 * 2**20); del x, y\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)\n"
    )
    faults = {
        mode: int(
            subprocess.run(
                [sys.executable, "-c", script, mode],
                capture_output=True,
                text=True,
                check=True,
                cwd=pathlib.Path(__file__).resolve().parents[1],
            ).stdout
        )
        for mode in ("off", "on")
    }
    pages_per_cycle = 80 * 2**20 // 4096
    assert faults["off"] > 20 * pages_per_cycle and faults["on"] < 6 * pages_per_cycle, faults
