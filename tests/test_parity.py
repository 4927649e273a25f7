"""scripts/parity.py: the gate's arithmetic, the reference's metric names, and the smoke pipeline
(both codes, metrics, aggregation, figures, gate) end to end."""

import json
import math
import os
import pathlib
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import parity  # noqa: E402


def test_gate_within_two_combined_sem_by_hand():
    # ours 1, 2, 3: mean 2, SEM 1/sqrt(3); reference 2, 4, 6: mean 4, SEM 2/sqrt(3); combined sqrt(5/3)
    g = parity.gate([1.0, 2.0, 3.0], [2.0, 4.0, 6.0])
    assert g["combined_sem"] == pytest.approx(math.sqrt(5.0 / 3.0))
    assert g["difference_in_sem"] == pytest.approx(-2.0 / math.sqrt(5.0 / 3.0))  # -1.55: passes
    assert g["passed"]
    # reference 5, 6, 7: combined sqrt(2/3), difference -4 = -4.9 combined SEM: fails
    g = parity.gate([1.0, 2.0, 3.0], [5.0, 6.0, 7.0])
    assert g["difference_in_sem"] == pytest.approx(-4.0 / math.sqrt(2.0 / 3.0)) and not g["passed"]
    assert parity.gate([9.0, 10.0, 11.0], [1.0, 2.0, 3.0])["passed"]  # above the reference


def test_final_return_is_the_mean_of_the_last_tenth_of_episodes():
    returns = np.arange(1.0, 21.0)  # 20 episodes: the last 2
    assert parity.final_return(returns) == pytest.approx(19.5)
    assert parity.final_return(np.array([3.0, 5.0])) == 5.0  # at least one episode
    assert parity.initial_return(returns) == pytest.approx(1.5) and parity.initial_return(np.array([3.0, 5.0])) == 3.0


def test_a_task_without_the_reference_reports_where_each_code_started_and_ended():
    summary = {
        "walker_stand": {
            "frames": 40.0,
            "dreamer": {"final_return": {0: 500.0, 1: 300.0}, "initial_return": {0: 150.0, 1: 160.0}},
        }
    }
    text, status = parity.report(summary)
    assert status == 0 and "walker_stand: no gate (finished episodes from dreamer only)" in text
    assert "dreamer: first 10% of episodes 155.0 -> last 10% 400.0 (2 seeds)" in text


def test_reference_metrics_take_this_librarys_names():
    lines = parity.convert_reference(
        [
            {"step": 0, "dataset_size": 100.0, "train_return": -1200.0},  # prefill
            {"step": 400, "train_return": -900.0, "train_length": 100.0},
            {"step": 400, "model_loss": 8.0, "value_loss": 2.0, "kl": 1.5},
        ],
        2,
    )
    assert lines[0] == {"step": 200, "dataset_size": 100.0, "episode_return": -1200.0}
    assert lines[1] == {"step": 400, "episode_return": -900.0, "episode_length": 100.0}
    assert lines[2]["critic_loss"] == 2.0 and lines[2]["world_model_loss"] == 8.0 and lines[2]["kl"] == 1.5
    ours = parity.with_world_model_loss([{"step": 400, "model_loss": 10.0, "entropy_loss": 2.5}])
    assert ours[0]["world_model_loss"] == 7.5


def test_reference_gets_this_librarys_values_of_the_shared_keys():
    import run_experiments

    spec = run_experiments.load_experiments()
    run = run_experiments.expand(spec, "parity", ROOT / "runs")[0]
    config = run_experiments._resolve(run.configs, run.overrides)
    args = parity.reference_args(config, 0, pathlib.Path("/tmp/ref"), 1)
    given = dict(zip(args[::2], args[1::2]))
    assert given["--task"] == "gym_Pendulum-v1" and given["--dyn_deter"] == "128" and given["--train_ratio"] == "256"
    assert given["--dyn_rec_depth"] == "1" and given["--reward_head.outscale"] == "0"
    assert given["--encoder.mlp_units"] == "128" and given["--steps"] == "20000"


@pytest.mark.parametrize("codes", [("dreamer",), ("dreamerv3-torch",), ("dreamer", "dreamerv3-torch")])
def test_codes_trains_only_the_codes_asked_for(tmp_path, monkeypatch, codes):
    import dataclasses

    import run_experiments

    spec = run_experiments.load_experiments()
    run = run_experiments.expand(spec, "parity", tmp_path / "runs", tasks=["pendulum"])[0]
    run = dataclasses.replace(run, logdir=tmp_path / "runs/parity/pendulum/dreamer/0")
    config = run_experiments._resolve(run.configs, run.overrides)
    launched = []
    monkeypatch.setattr(
        run_experiments, "launch_timed", lambda command, cwd, log, env: (launched.append(command), (0, 12.0))[1]
    )
    results = parity.run_pair(run, config, 1, tmp_path / "ref", tmp_path / "out", codes)
    assert sorted(name for name, _ in results) == sorted(codes)
    ran_reference = any(str(parity.REF_SCRIPT) in map(str, c) for c in launched)
    assert ran_reference == ("dreamerv3-torch" in codes) and len(launched) == len(codes)
    # the reference's done marker (its wall time, for the time-per-frame ratio) only where it ran
    marker = tmp_path / "runs/parity/pendulum/dreamerv3-torch/0/done.json"
    assert marker.exists() == ran_reference


def test_a_variant_of_this_library_trains_alone_never_beside_a_second_reference(tmp_path, monkeypatch):
    """dreamer_bf16 (the Pendulum runs in bf16) is gated against the reference's dreamer-paired runs:
    its own seed must not launch the reference again."""
    import dataclasses

    import run_experiments

    spec = run_experiments.load_experiments()
    runs = run_experiments.expand(spec, "parity", tmp_path / "runs", tasks=["pendulum"], methods=["dreamer_bf16"])
    assert [r.seed for r in runs] == [0, 1, 2] and all("--cpu_precision" in r.overrides for r in runs)
    run = dataclasses.replace(runs[0], logdir=tmp_path / "runs/parity/pendulum/dreamer_bf16/0")
    config = run_experiments._resolve(run.configs, run.overrides)
    assert config.cpu_precision == 16 and not config.use_plan
    launched = []
    monkeypatch.setattr(
        run_experiments, "launch_timed", lambda command, cwd, log, env: (launched.append(command), (0, 12.0))[1]
    )
    results = parity.run_pair(run, config, 1, tmp_path / "ref", tmp_path / "out", ("dreamer_bf16", "dreamerv3-torch"))
    assert [name for name, _ in results] == ["dreamer_bf16"] and len(launched) == 1
    assert not (tmp_path / "runs/parity/pendulum/dreamerv3-torch").exists()


def test_every_code_of_this_library_gets_its_own_gate_line(tmp_path):
    """Three codes, two seeds each, written as collected metrics: dreamer within 2 combined SEM of
    the reference, dreamer_bf16 far below it -> a PASS line, a FAIL line and exit status 1; the CSV
    and the figures carry all three."""
    finals = {"dreamer": [-160.0, -170.0], "dreamer_bf16": [-400.0, -410.0], "dreamerv3-torch": [-150.0, -165.0]}
    for code, values in finals.items():
        for seed, final in enumerate(values):
            run = tmp_path / "runs/parity/pendulum" / code / str(seed)
            run.mkdir(parents=True)
            # 10 episodes of 200 frames: the last (10% of 10) is the final return
            lines = [
                {
                    "step": 200 * (i + 1),
                    "episode_return": -1000.0 + 50 * i,
                    "elapsed_seconds": 10.0 * (i + 1) * (0.5 if code != "dreamerv3-torch" else 1.0),
                }
                for i in range(9)
            ]
            lines.append(
                {
                    "step": 2000,
                    "episode_return": final,
                    "elapsed_seconds": 100.0 * (0.5 if code != "dreamerv3-torch" else 1.0),
                }
            )
            (run / "metrics.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
            if seed == 0:  # dreamer and the reference ran seed 0 side by side; bf16 later on the same boot
                started = "2026-12-20T10:00:00Z" if code != "dreamer_bf16" else "2026-12-20T12:00:00Z"
                (run / "machine.jsonl").write_text(json.dumps({"boot_id": "boot-a", "time": started}) + "\n")
    summary, rows = parity.analyse(tmp_path, {"pendulum": 2000.0})
    gates = summary["pendulum"]["gates"]
    assert summary["pendulum"]["dreamer"]["machines"][0][0]["boot_id"] == "boot-a"
    assert gates["dreamer"]["side_by_side_seeds"] == [0]
    assert gates["dreamer"]["side_by_side_wall_time_ratio"] == pytest.approx(0.5)
    assert gates["dreamer_bf16"]["side_by_side_wall_time_ratio"] is None  # one boot, two hours apart
    assert list(gates) == ["dreamer", "dreamer_bf16"]
    # dreamer: -165 +- 5 against -157.5 +- 7.5: -7.5 / sqrt(25 + 56.25) = -0.83 combined SEM
    assert (
        gates["dreamer"]["difference_in_sem"] == pytest.approx(-7.5 / math.sqrt(81.25)) and gates["dreamer"]["passed"]
    )
    assert not gates["dreamer_bf16"]["passed"] and gates["dreamer_bf16"]["wall_time_ratio"] == pytest.approx(0.5)
    assert summary["pendulum"]["gate"] == gates["dreamer"]  # base DreamerV3's gate, under its old key
    text, status = parity.report(summary)
    assert status == 1
    assert (
        "pendulum: PASS  this library -165.0" in text and "pendulum: FAIL  this library (dreamer_bf16) -405.0" in text
    )
    assert "0.50x side by side (seed 0)" in text and "n/a side by side" in text
    parity.write_outputs(tmp_path, summary, rows)
    codes = {line.split(",")[1] for line in (tmp_path / "curves.csv").read_text().splitlines()[1:]}
    assert codes == set(finals)
    assert (tmp_path / "return_pendulum.png").stat().st_size > 0


def test_the_like_for_like_wall_ratio_takes_only_seeds_whose_runs_ran_side_by_side():
    """Seed 0: one start each on boot a, 2 minutes apart (0.6x). Seed 1: two VMs (left out, though
    its 3x would dominate a pooled ratio). Seed 2: this library's run resumed once (two starts). Seed
    3: no records (runs from before them). Seed 4: one boot, 3 hours apart. Seed 5: no boot known."""
    at = lambda boot, clock: {"boot_id": boot, "time": f"2026-12-20T{clock}:00Z"}
    ours = {
        "machines": {
            0: [at("a", "10:00")],
            1: [at("b", "10:00")],
            2: [at("c", "10:00"), at("c", "11:00")],
            3: [],
            4: [at("d", "10:00")],
            5: [at(None, "10:00")],
        },
        "seconds": {0: 60.0, 1: 300.0, 2: 50.0, 3: 10.0, 4: 10.0, 5: 10.0},
    }
    reference = {
        "machines": {
            0: [at("a", "10:02")],
            1: [at("x", "10:00")],
            2: [at("c", "10:00")],
            3: [],
            4: [at("d", "13:00")],
            5: [at(None, "10:00")],
        },
        "seconds": {seed: 100.0 for seed in range(6)},
    }
    got = parity.side_by_side_ratio(ours, reference)
    assert got["side_by_side_seeds"] == [0] and got["side_by_side_wall_time_ratio"] == pytest.approx(0.6)
    ours["machines"][2] = [at("c", "10:09")]  # one start, 9 minutes apart: seed 2 counts too
    got = parity.side_by_side_ratio(ours, reference)
    assert got["side_by_side_seeds"] == [0, 2] and got["side_by_side_wall_time_ratio"] == pytest.approx(110.0 / 200.0)
    ours["machines"] = {seed: [] for seed in ours["machines"]}
    assert parity.side_by_side_ratio(ours, reference) == {
        "side_by_side_wall_time_ratio": None,
        "side_by_side_seeds": [],
    }


def test_an_unknown_code_is_named_with_the_known_ones(capsys):
    assert parity.main(["--codes", "dreamer_fp8", "--analyse-only", "--out", "/nonexistent"]) == 2
    err = capsys.readouterr().err
    assert "unknown code(s) dreamer_fp8" in err and "dreamer, dreamer_bf16, dreamerv3-torch" in err


def _resident_mb() -> float:
    for line in pathlib.Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS in /proc/self/status")


def test_a_resumed_reference_run_counts_its_earlier_starts_training_time(tmp_path):
    """elapsed_seconds of a reference run that resumes from its latest.pt continues from the last
    value logged (a line cut by the kill is skipped); a fresh run, or one without its checkpoint
    (the reference starts over), counts from zero."""
    lines = [
        {"step": 0, "elapsed_seconds": 1.0},
        {"step": 2000, "model_loss": 3.0},
        {"step": 12000, "elapsed_seconds": 3144.3},
    ]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines) + '{"step": 12000, "mod')
    assert parity.run_ref.resumed_seconds(tmp_path) == 0.0  # no latest.pt: it starts over
    (tmp_path / "latest.pt").write_bytes(b"")
    assert parity.run_ref.resumed_seconds(tmp_path) == pytest.approx(3144.3)
    assert parity.run_ref.resumed_seconds(tmp_path / "fresh") == 0.0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim and /proc are Linux's")
def test_the_harness_hands_freed_heap_memory_back():
    """The reference's resident memory grew with its freed buffers (glibc keeps them in the heap):
    the harness trims once per log line. Here 200 MB of 64 KiB heap blocks are freed behind one
    block still in use (so glibc cannot shrink the heap's top): the trim must return them."""
    import ctypes

    libc = ctypes.CDLL("libc.so.6")
    libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    size, count = 64 * 1024, 3200
    blocks = [libc.malloc(size) for _ in range(count)]
    for block in blocks:
        ctypes.memset(block, 1, size)  # touch every page: resident
    for block in blocks[:-1]:
        libc.free(block)
    before = _resident_mb()
    assert parity.run_ref.release_freed_memory()
    after = _resident_mb()
    libc.free(blocks[-1])
    assert before - after > 100, (before, after)


def test_the_harness_renders_only_where_a_network_reads_the_image():
    config = lambda encoder, decoder: SimpleNamespace(encoder={"cnn_keys": encoder}, decoder={"cnn_keys": decoder})
    assert not parity.run_ref.images_read(config("$^", "$^"))  # dmc_proprio
    assert parity.run_ref.images_read(config("image", "image"))  # dmc_vision
    assert parity.run_ref.images_read(config("$^", "image"))  # decoded only: still read
    assert not parity.run_ref.images_read(config("$^", "orientations"))


# In a subprocess: the harness's shims put a stand-in `gym` module into sys.modules; run outside the
# repository, whose `envs` package would shadow the reference's (a namespace package) from the cwd.
_UNRENDERED_DMC = """
import sys
import numpy as np
sys.path.insert(0, sys.argv[1]); sys.path.insert(0, sys.argv[2])
import run_ref
run_ref.install_shims()
import envs.dmc as dmc
rendered = dmc.DeepMindControl("walker_stand", 2, (64, 64), seed=3)
original = dmc.DeepMindControl.render
run_ref.skip_unread_renders(dmc)
rendered.render = original.__get__(rendered)   # the class is patched: this instance keeps the original
black = dmc.DeepMindControl("walker_stand", 2, (64, 64), seed=3)
def no_render(*args, **kwargs):
    raise AssertionError("rendered")
black._env.physics.render = no_render
first = [rendered.reset(), black.reset()]
assert first[0]["image"].std() > 0, "the unpatched env renders a real frame"
action = np.full(rendered.action_space.shape, 0.3, np.float32)
for obs in [first] + [[rendered.step(action)[0], black.step(action)[0]] for _ in range(5)]:
    seen, unread = obs
    assert unread["image"].shape == (64, 64, 3) and not unread["image"].any()
    assert seen.keys() == unread.keys()
    for key in seen:
        if key != "image":
            np.testing.assert_array_equal(np.asarray(seen[key]), np.asarray(unread[key]))
print("ok")
"""


@pytest.mark.slow
def test_an_unrendered_dmc_step_gives_the_same_vectors_and_a_black_frame(tmp_path):
    ref = parity.run_ref.reference_dir()
    if ref is None:
        pytest.skip(f"dreamerv3-torch not found: {parity.run_ref.MISSING}")
    result = subprocess.run(
        [sys.executable, "-c", _UNRENDERED_DMC, str(ROOT / "scripts/reference"), str(ref)],
        cwd=tmp_path,
        env={**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0 and "ok" in result.stdout, result.stdout[-2000:] + result.stderr[-3000:]


def run_smoke(tmp_path, **env):
    environment = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1", **env}
    return subprocess.run(
        [
            sys.executable,
            "scripts/parity.py",
            "--smoke",
            "--root",
            str(tmp_path / "runs"),
            "--out",
            str(tmp_path / "out"),
        ],
        cwd=ROOT,
        env=environment,
        capture_output=True,
        text=True,
        timeout=900,
    )


@pytest.mark.slow
def test_smoke_runs_both_codes_and_the_gate_matches_the_metrics(tmp_path):
    if parity.run_ref.reference_dir() is None:
        pytest.skip(f"dreamerv3-torch not found: {parity.run_ref.MISSING} (the no-reference path is tested below)")
    result = run_smoke(tmp_path)
    assert result.returncode in (0, 1), result.stdout[-3000:] + result.stderr[-3000:]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())["pendulum"]
    # the final returns recomputed from the raw metrics of each code: the mean of the last 10% of the
    # episodes that ended by 600 frames (the reference runs one chunk past it)
    raw = {
        "dreamer": ("episode_return", tmp_path / "runs/parity/pendulum/dreamer/0/metrics.jsonl"),
        "dreamerv3-torch": ("train_return", tmp_path / "runs/parity/pendulum/dreamerv3-torch/0/metrics.jsonl"),
    }
    finals = {}
    for code, (key, path) in raw.items():
        returns = [r[key] for r in map(json.loads, path.read_text().splitlines()) if key in r and r["step"] <= 600]
        assert len(returns) == 3  # 600 frames of 200-frame episodes
        finals[code] = returns[-1]  # ceil(10% of 3) = the last one
        assert summary[code]["final_return"]["0"] == pytest.approx(finals[code])
    passed = finals["dreamer"] >= finals["dreamerv3-torch"]  # one seed each: no SEM, the gate is ">="
    assert summary["gate"]["passed"] is passed and result.returncode == (0 if passed else 1)
    assert ("PASS" if passed else "FAIL") in result.stdout
    # both ran side by side on this machine, and each code's run recorded it: a like-for-like ratio
    assert summary["gate"]["side_by_side_seeds"] == [0]
    assert "side by side (seed 0)" in result.stdout
    for name in (
        "return_pendulum.png",
        "losses_pendulum.png",
        "curves.csv",
        "runs/parity/pendulum/dreamerv3-torch/0/metrics.jsonl",
    ):
        assert (tmp_path / "out" / name).stat().st_size > 0
    codes = {line.split(",")[1] for line in (tmp_path / "out" / "curves.csv").read_text().splitlines()[1:]}
    assert codes == {"dreamer", "dreamerv3-torch"}


@pytest.mark.slow
def test_smoke_without_the_reference_says_so_and_runs_this_library_alone(tmp_path):
    result = run_smoke(tmp_path, DREAMERV3_TORCH=str(tmp_path / "nowhere"))
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "dreamerv3-torch not found" in result.stdout and "pendulum: no gate" in result.stdout
    assert (tmp_path / "runs/parity/pendulum/dreamer/0/done.json").exists()
    assert not (tmp_path / "runs/parity/pendulum/dreamerv3-torch").exists()


def test_analysing_one_task_keeps_the_other_tasks_in_the_summary(tmp_path):
    """``--tasks walker_stand`` trains and collects walker only; summary.json and curves.csv, which
    are rewritten whole, still hold Pendulum's runs already in OUT."""
    out = tmp_path / "out"
    for task, final in (("pendulum", -170.0), ("walker_stand", 260.0)):
        for code in ("dreamer", "dreamerv3-torch"):
            run = out / "runs/parity" / task / code / "0"
            run.mkdir(parents=True)
            lines = [
                {"step": 100 * (i + 1), "episode_return": final - 10 * (9 - i), "elapsed_seconds": 5.0 * (i + 1)}
                for i in range(10)
            ]
            (run / "metrics.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    code = parity.main(
        ["--analyse-only", "--root", str(tmp_path / "runs"), "--out", str(out), "--tasks", "walker_stand"]
    )
    assert code == 0  # one seed each, equal finals: the gate's ">=" holds
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary) == ["pendulum", "walker_stand"]
    # the exit status is the chosen tasks': Pendulum's failing gate is printed, walker's decides
    assert summary["pendulum"]["gate"]["passed"] and parity.report(summary, ["walker_stand"])[1] == 0
    summary["pendulum"]["gates"]["dreamer"]["passed"] = False
    assert parity.report(summary, ["walker_stand"])[1] == 0 and parity.report(summary)[1] == 1
    assert summary["pendulum"]["dreamer"]["final_return"] == {"0": -170.0}
    assert {line.split(",")[0] for line in (out / "curves.csv").read_text().splitlines()[1:]} == {
        "pendulum",
        "walker_stand",
    }


def test_the_decoder_losses_drawn_are_the_ones_every_code_logs():
    ours = {0: [{"step": 1, "model_loss": 1.0, "height_loss": 0.1, "velocity_loss": 0.2, "entropy_loss": 0.3}]}
    reference = {
        0: [{"step": 1, "model_loss": 1.0, "height_loss": 0.1, "velocity_loss": 0.2, "value_loss": 0.4}],
        1: [{"step": 1, "orientations_loss": 0.5}],
    }
    assert parity.loss_names({"dreamer": ours, "dreamerv3-torch": reference}) == [
        "world_model_loss",
        "reward_loss",
        "height_loss",
        "velocity_loss",
        "kl",
    ]
    assert parity.loss_names({}) == ["world_model_loss", "reward_loss", "kl"]
