"""scripts/run_experiments.py: the grid of experiments.yaml, skip/resume, the local and Ray
backends; the time_budget key (parse, stop early, count the time of earlier starts)."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

import configuration
import dreamer
import tools
from tests import synthetic  # noqa: F401  (registers PushRight-v0)

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import run_experiments as rx  # noqa: E402

SPEC = rx.load_experiments()
# Two real dreamer.py runs at tiny size: the small maze (32x32, 4x4 cells) with the tiny model.
TINY_MAZE = [
    "maze_porosity_small",
    "--tasks",
    "maze_p0.8",
    "--methods",
    "dreamer",
    "--blocks",
    "tiny",
    "--steps",
    "300",
    "--set",
    "log_every=100",
    "--threads",
    "1",
]


def runs(experiment, **kwargs):
    return rx.expand(SPEC, experiment, pathlib.Path("/r"), **kwargs)


# --------------------------------------------------------------------------- the grid


@pytest.mark.parametrize(
    "experiment, count",
    [
        ("maze_porosity", 6 * 4 * 5),
        ("dmc", 6 * 3 * 5),
        ("crafter", 3 * 5),
        ("maze_porosity_small", 6 * 4 * 3),
        ("dmc_small", 6 * 3 * 3),
        ("crafter_small", 3 * 3),
        ("ablate_mpc", 2 * 3 * 5),
        ("ablate_mpc_small", 2 * 3 * 3),
        ("ablate_meta_reward", (4 * 4 + 4) * 5),
        ("sweep_choices", (4 * 3 + 3) * 5),
        ("sweep_seq_length", (4 * 4 + 5) * 5),
        ("ablate_score_source", (1 + 4) * 6 * 5),
        ("ablate_score_source_small", (1 + 4) * 6 * 3),
    ],
)
def test_grid_expands_to_the_papers_runs(experiment, count):
    expanded = runs(experiment)
    assert len(expanded) == count
    assert len({r.logdir for r in expanded}) == count  # no two runs share a logdir


def test_maze_porosity_logdirs_and_commands():
    expanded = runs("maze_porosity")
    assert {r.task for r in expanded} == {"maze_p0", "maze_p0.1", "maze_p0.2", "maze_p0.4", "maze_p0.6", "maze_p0.8"}
    assert {r.seed for r in expanded} == {0, 409, 412, 643, 996}
    by_method = {r.method: r for r in expanded if r.task == "maze_p0.1" and r.seed == 409}
    assert set(by_method) == {"dreamer", "plan", "plan2explore", "ppo"}
    run = by_method["plan2explore"]
    assert run.logdir == pathlib.Path("/r/maze_porosity/maze_p0.1/plan2explore/409")
    assert run.command("python") == [
        "python",
        "dreamer.py",
        "--configs",
        "maze",
        "no_plan",
        "plan2explore",
        "--maze.porosity",
        "0.1",
        "--seed",
        "409",
        "--logdir",
        str(run.logdir),
    ]
    assert by_method["dreamer"].configs == ("maze", "no_plan")
    assert by_method["plan"].configs == ("maze",)
    assert by_method["ppo"].script == "scripts/ppo.py" and by_method["ppo"].configs == ("maze",)


def test_dmc_and_crafter_commands_carry_task_seeds_and_the_24h_budget():
    dmc = runs("dmc")
    assert {r.seed for r in dmc} == {0, 413, 604, 765, 891}
    run = next(r for r in dmc if r.task == "dmc_hopper_hop" and r.method == "plan" and r.seed == 413)
    assert run.command("python") == [
        "python",
        "dreamer.py",
        "--configs",
        "dmc_vision",
        "--time_budget",
        "24h",
        "--task",
        "dmc_hopper_hop",
        "--seed",
        "413",
        "--logdir",
        "/r/dmc/dmc_hopper_hop/plan/413",
    ]
    assert {r.seed for r in runs("crafter")} == {0, 11, 413, 891, 920}
    assert {r.task for r in runs("crafter")} == {"crafter_reward"}


def test_small_variants_use_cpu_blocks_first_three_seeds_and_no_budget():
    maze = runs("maze_porosity_small")
    assert {r.seed for r in maze} == {0, 409, 412}
    assert all(r.configs[:2] == ("maze", "maze_small") for r in maze)
    dmc = runs("dmc_small")
    assert all(r.configs[:2] == ("dmc_vision", "cpu_bench") and "--time_budget" not in r.overrides for r in dmc)
    assert {r.seed for r in runs("crafter_small")} == {0, 11, 413}
    assert str(runs("dmc_small")[0].logdir).startswith("/r/dmc_small/")


@pytest.fixture
def blocks_read_once(monkeypatch):
    """configs.yaml parsed once for the test, not once per load_config (pure-Python YAML: 0.1 s).
    Patched where load_config looks it up (configuration), not on the tools shim."""
    blocks = tools.read_blocks()
    monkeypatch.setattr(configuration, "read_blocks", lambda path=None: json.loads(json.dumps(blocks)))


def test_every_run_of_every_experiment_resolves_to_a_valid_config(blocks_read_once):
    seen = set()
    for name in rx.experiment_names(SPEC):
        for run in runs(name):
            assert run.script in ("dreamer.py", "scripts/ppo.py"), run.script
            if (run.configs, run.overrides) in seen:
                continue
            seen.add((run.configs, run.overrides))
            config = tools.load_config(run.configs, [*run.overrides, "--seed", str(run.seed)])  # ppo keys too
            if run.script == "dreamer.py":  # the planner is on in every method but the baselines
                assert config.use_plan == (run.method not in ("dreamer", "dreamer_bf16", "plan2explore", "random")), (
                    name,
                    run.method,
                )


def _behaviour(config):
    """The config minus what names a run, with the meta-reward weights up to scale (PPO normalises
    advantages per minibatch: (0.5, 0.5) trains as (1, 1))."""
    data = config.to_dict()
    data.pop("logdir"), data.pop("seed")
    total = data["rew_multiplier"] + data["ent_multiplier"]
    data["rew_multiplier"], data["ent_multiplier"] = data["rew_multiplier"] / total, data["ent_multiplier"] / total
    return json.dumps(data, sort_keys=True)


@pytest.mark.parametrize(
    "experiment",
    [
        "ablate_mpc",
        "ablate_meta_reward",
        "sweep_choices",
        "sweep_seq_length",
        "ablate_meta_reward_small",
        "ablate_score_source",
        "ablate_score_source_small",
    ],
)
def test_no_two_variants_of_an_ablation_train_the_same(experiment, blocks_read_once):
    groups = {}
    for run in runs(experiment, seeds=1):
        groups.setdefault(run.task, []).append(
            _behaviour(tools.load_config(run.configs, [*run.overrides, "--seed", "0"]))
        )
    assert groups and all(len(behaviours) >= 2 for behaviours in groups.values()), groups.keys()  # variants to compare
    for task, behaviours in groups.items():
        assert len(set(behaviours)) == len(behaviours), task


def test_meta_reward_variants_are_the_distinct_ones():
    methods = lambda task: {r.method for r in runs("ablate_meta_reward") if r.task == task}
    assert methods("dmc_walker_walk") == {"dreamer", "meta_entropy", "meta_reward", "plan"}
    assert methods("crafter_reward") == {"dreamer", "plan", "meta_reward", "meta_mix"}


def test_score_source_ablation_scores_prior_disagreement_and_both_beside_its_references(blocks_read_once):
    for experiment in ("ablate_score_source", "ablate_score_source_small"):
        for task in ("maze_p0", "dmc_walker_walk"):
            expanded = {r.method: r for r in runs(experiment, seeds=1) if r.task == task}
            assert set(expanded) == {
                "dreamer",
                "plan2explore",
                "plan",
                "score_disagreement",
                "score_entropy_disagreement",
                "plan_p2e",
            }
            resolved = {m: tools.load_config(r.configs, [*r.overrides, "--seed", "0"]) for m, r in expanded.items()}
            source = {
                m: (c.use_plan, c.expl_behavior, c.plan_entropy_source, c.plan_novelty_weight)
                for m, c in resolved.items()
            }
            assert source == {
                "dreamer": (False, "greedy", "prior", 0.0),
                "plan2explore": (False, "plan2explore", "prior", 0.0),
                "plan": (True, "greedy", "prior", 0.0),
                "score_disagreement": (True, "greedy", "disagreement", 0.0),
                "score_entropy_disagreement": (True, "greedy", "prior", 1.0),
                "plan_p2e": (True, "plan2explore", "prior", 1.0),
            }, (experiment, task)
    assert runs("ablate_score_source_small", seeds=1)[0].configs[:2] == ("maze", "maze_small")


def test_mpc_runs_get_ninety_percent_of_the_steps():
    mpc = [r for r in runs("ablate_mpc") if r.method == "plan_mpc"]
    maze = next(r for r in mpc if r.task == "maze_p0")
    assert maze.overrides[-2:] == ("--steps", "315000")  # 0.9 x the maze's 3.5e5
    scaled = [r for r in runs("ablate_mpc", steps=500) if r.method == "plan_mpc"]
    assert all(r.overrides.count("--steps") == 1 and r.overrides[-2:] == ("--steps", "450") for r in scaled)
    plain = [r for r in runs("ablate_mpc", steps=500) if r.method == "plan"]
    assert all(r.overrides[-2:] == ("--steps", "500") for r in plain)


def test_overrides_seeds_blocks_and_filters_pass_through():
    expanded = runs(
        "maze_porosity_small",
        steps=500,
        seeds=2,
        sets=["train_ratio=64", "--maze.blur=1"],
        blocks=["tiny"],
        methods=["dreamer", "plan"],
        tasks=["maze_p0.2"],
    )
    assert len(expanded) == 2 * 2
    for run in expanded:
        assert run.configs[-1] == "tiny"
        assert run.overrides[-6:] == ("--train_ratio", "64", "--maze.blur", "1", "--steps", "500")
    with pytest.raises(rx.ExperimentError, match="key=value"):
        runs("dmc", sets=["train_ratio"])
    with pytest.raises(rx.ExperimentError, match="unknown method"):
        runs("dmc", methods=["planx"])
    with pytest.raises(rx.ExperimentError, match="closest: maze_porosity"):
        runs("maze_porosit")


def test_dry_run_lists_every_run_with_its_command(capsys):
    assert rx.main(["maze_porosity", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert out.strip().endswith("120 runs")
    assert "python scripts/ppo.py --configs maze --maze.porosity 0.8 --seed 996 --logdir" in out
    assert rx.main(["--list"]) == 0
    listing = capsys.readouterr().out
    assert "maze_porosity " in listing and " 120 runs" in listing and "maze_porosity_small" in listing
    assert rx.main(["no_such_experiment", "--dry-run"]) == 2


# --------------------------------------------------------------------------- finished or not


def test_a_finished_run_is_skipped_and_a_shorter_or_unfinished_one_is_not(tmp_path, capsys):
    run = rx.expand(SPEC, "maze_porosity_small", tmp_path, tasks=["maze_p0"], methods=["plan"], seeds=1, steps=500)[0]
    run.logdir.mkdir(parents=True)
    assert not rx.is_finished(run)  # no marker (never run, or interrupted)
    tools.write_done_marker(run.logdir, frames=400, elapsed_s=10.0, reason="steps")
    assert not rx.is_finished(run)  # finished at 400 frames, asked for 500: relaunch to continue
    tools.write_done_marker(run.logdir, frames=500, elapsed_s=10.0, reason="steps")
    assert rx.is_finished(run)
    budget = rx.expand(
        SPEC,
        "maze_porosity_small",
        tmp_path / "b",
        tasks=["maze_p0"],
        methods=["plan"],
        seeds=1,
        steps=500,
        sets=["time_budget=5s"],
    )[0]
    budget.logdir.mkdir(parents=True)
    tools.write_done_marker(budget.logdir, frames=100, elapsed_s=5.2, reason="time_budget")
    assert rx.is_finished(budget)
    # The runner starts nothing for it and says so.
    code = rx.main(
        [
            "maze_porosity_small",
            "--tasks",
            "maze_p0",
            "--methods",
            "plan",
            "--seeds",
            "1",
            "--steps",
            "500",
            "--root",
            str(tmp_path),
        ]
    )
    out = capsys.readouterr().out
    assert code == 0 and "skip   maze_porosity_small/maze_p0/plan/0" in out
    assert "0 done, 0 failed, 1 skipped" in out and not run.log_path.exists()


def test_a_run_collected_into_committed_results_is_skipped_on_a_fresh_root(tmp_path, capsys):
    """A campaign spans machines: ``--collected`` reads the done markers that collect scripts copy
    into results/ (no logdir on the new machine), and only the missing seeds are trained."""
    args = ["maze_porosity_small", "--tasks", "maze_p0", "--methods", "plan", "--seeds", "2", "--steps", "500"]
    fresh, collected = tmp_path / "fresh_root", tmp_path / "results_runs"
    first, second = rx.expand(
        SPEC, "maze_porosity_small", fresh, tasks=["maze_p0"], methods=["plan"], seeds=2, steps=500
    )
    copy = rx.collected_dir(first, collected)
    copy.mkdir(parents=True)
    tools.write_done_marker(copy, frames=400, elapsed_s=10.0, reason="steps")
    assert not rx.is_finished(first, collected)  # a shorter copied run does not count
    tools.write_done_marker(copy, frames=500, elapsed_s=10.0, reason="steps")
    assert rx.is_finished(first, collected) and not rx.is_finished(first)
    assert not rx.is_finished(second, collected)
    assert rx.main([*args, "--root", str(fresh), "--collected", str(collected), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert f"{first.name} [finished: skipped]" in out
    assert f"{second.name} [finished" not in out and f"{second.name}\n" in out
    # A real start trains nothing for the collected seed and says where its marker is.
    one_seed = [a if a != "2" else "1" for a in args]
    assert rx.main([*one_seed, "--root", str(fresh), "--collected", str(collected)]) == 0
    out = capsys.readouterr().out
    assert f"skip   {first.name} (finished: {copy / tools.DONE_MARKER})" in out and "1 skipped" in out
    assert not first.logdir.exists()
    # Without --collected the fresh root trains both; a missing folder is a clear error, not a silent skip of nothing.
    assert rx.main([*args, "--root", str(fresh), "--dry-run"]) == 0
    assert "[finished" not in capsys.readouterr().out
    assert rx.main([*args, "--root", str(fresh), "--collected", str(tmp_path / "nope"), "--dry-run"]) == 2
    assert "--collected" in capsys.readouterr().err


def test_failed_runs_are_reported_with_their_log_and_the_others_carry_on(tmp_path, capsys):
    ok = tmp_path / "ok.py"  # "trains" and marks its logdir finished, as dreamer.py does
    ok.write_text(
        "import json, pathlib, sys; print('trained', sys.argv[1:]); "
        "logdir = pathlib.Path(sys.argv[sys.argv.index('--logdir') + 1]); "
        "(logdir / 'done.json').write_text(json.dumps({'frames': 10**9}))\n"
    )
    spec = {
        "methods": {"good": {"script": str(ok)}, "bad": {"script": "scripts/no_such_script.py"}},
        "suites": {"s": {"blocks": ["tiny"], "seeds": [0, 1]}},
        "experiments": {"e": {"groups": [{"suite": "s", "tasks": ["t"], "methods": ["bad", "good"]}]}},
    }
    path = tmp_path / "experiments.yaml"
    path.write_text(json.dumps(spec))  # JSON is YAML
    code = rx.main(["e", "--experiments", str(path), "--root", str(tmp_path / "runs"), "--workers", "2"])
    out = capsys.readouterr().out
    assert code == 1
    assert "2 done, 2 failed, 0 skipped" in out
    for seed in (0, 1):
        log = tmp_path / "runs" / "e" / "t" / "bad" / str(seed) / "run.log"
        assert f"failed: e/t/bad/{seed} (exit 2): {log}" in out and "no_such_script" in log.read_text()
        assert "trained" in (tmp_path / "runs" / "e" / "t" / "good" / str(seed) / "run.log").read_text()


def test_a_run_that_exits_0_without_finishing_is_interrupted_not_done(tmp_path, capsys):
    """dreamer.py exits 0 when a signal from elsewhere stops it; only done.json means finished."""
    quits = tmp_path / "quits.py"
    quits.write_text("print('stopped by SIGTERM, checkpoint written')\n")
    spec = {
        "methods": {"quits": {"script": str(quits)}},
        "suites": {"s": {"blocks": ["tiny"], "seeds": [0]}},
        "experiments": {"e": {"groups": [{"suite": "s", "tasks": ["t"], "methods": ["quits"]}]}},
    }
    path = tmp_path / "experiments.yaml"
    path.write_text(json.dumps(spec))
    code = rx.main(["e", "--experiments", str(path), "--root", str(tmp_path / "runs")])
    out = capsys.readouterr().out
    assert code == 130 and "0 done" in out and "1 interrupted" in out and "interrupted: e/t/quits/0" in out


# --------------------------------------------------------------------------- time_budget


@pytest.mark.parametrize(
    "text, seconds",
    [
        ("24h", 86400.0),
        ("90m", 5400.0),
        ("3600s", 3600.0),
        ("3600", 3600.0),
        (3600, 3600.0),
        (2.5, 2.5),
        ("1h30m", 5400.0),
        ("1.5d", 129600.0),
        (None, None),
        (0, None),
        ("0", None),
        ("null", None),
        ("", None),
    ],
)
def test_parse_duration(text, seconds):
    assert tools.parse_duration(text) == seconds


@pytest.mark.parametrize("bad", ["abc", "24x", "-5", -1, "h", "1h-2m", True, [1]])
def test_parse_duration_rejects_bad_values(bad):
    with pytest.raises(ValueError, match="24h, 90m, 3600s"):
        tools.parse_duration(bad)


def test_bad_time_budget_is_a_one_line_config_error():
    with pytest.raises(tools.ConfigError) as error:
        tools.load_config([], ["--time_budget", "24hours"])
    message = str(error.value)
    assert "'time_budget'" in message and "'24hours'" in message and "90m" in message and "\n" not in message
    assert tools.load_config([], ["--time_budget", "90m"]).time_budget == "90m"
    assert tools.load_config([]).time_budget is None


PUSH_RIGHT = [
    "--use_plan",
    "False",
    "--task",
    "gym_tests.synthetic:PushRight-v0",
    "--action_repeat",
    "1",
    "--time_limit",
    "50",
    "--encoder.mlp_keys",
    ".*",
    "--encoder.cnn_keys",
    "$^",
    "--decoder.mlp_keys",
    ".*",
    "--decoder.cnn_keys",
    "$^",
    "--device",
    "cpu",
    "--steps",
    "1e6",
    "--prefill",
    "50",
    "--log_every",
    "50",
    "--checkpoint_every",
    "1e9",
]


@pytest.mark.slow
def test_time_budget_stops_early_and_a_resumed_run_counts_the_time_spent(tmp_path):
    config = lambda budget: tools.load_config(
        ["tiny"], [*PUSH_RIGHT, "--logdir", str(tmp_path), "--time_budget", budget]
    )
    first = dreamer.train(config("3s"))
    assert 3.0 <= first["elapsed"] < 6.0 and 0 < first["step"] < 1e6
    marker = tools.read_done_marker(tmp_path)
    assert marker["reason"] == "time_budget" and marker["frames"] == first["step"]
    started = time.monotonic()
    second = dreamer.train(config("6s"))  # 3 s more, not 6: the first start's seconds count
    assert 6.0 <= second["elapsed"] < 9.0 and second["step"] > first["step"]
    assert time.monotonic() - started < second["elapsed"]  # this start trained ~3 s, not ~6
    again = dreamer.train(config("6s"))  # spent: nothing more to do
    assert again["step"] == second["step"]
    # one machine record per start, at the frame and training seconds it began from
    records = tools.read_machine_records(tmp_path)
    repeat = config("6s").action_repeat
    assert [r["step"] for r in records] == [0, first["step"] * repeat, second["step"] * repeat]
    assert records[1]["elapsed_seconds"] == pytest.approx(first["elapsed"], abs=0.1)
    assert len({r["boot_id"] for r in records}) == 1 and all(r["matmul_gflops"] > 0 for r in records)


def test_a_machine_record_names_the_machine_and_leaves_the_random_stream_alone(tmp_path):
    import torch

    torch.manual_seed(5)
    expected = torch.rand(3)
    torch.manual_seed(5)
    record = tools.append_machine_record(tmp_path, torch.device("cpu"), step=40)
    assert torch.equal(torch.rand(3), expected)  # the matmul probe drew from its own generator
    assert record["step"] == 40 and record["threads"] == torch.get_num_threads()
    assert record["matmul_gflops"] > 0 and record["copy_gbs"] > 0
    assert 1 <= record["cores"] <= os.cpu_count() and record["torch"] == torch.__version__ and record["cpu"]
    if pathlib.Path("/proc/sys/kernel/random/boot_id").exists():  # Linux: the boot it ran in
        assert record["boot_id"] == pathlib.Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    with open(tmp_path / tools.MACHINE_RECORD, "ab") as f:
        f.write(b'{"step": 80, "cpu": "cut sho\xc3')  # a line a kill cut short, mid-character, is skipped
    assert tools.read_machine_records(tmp_path) == [json.loads(json.dumps(record))]
    tools.append_machine_record(tmp_path, torch.device("cpu"), step=80)  # starts a line of its own
    tools.append_machine_record(tmp_path, torch.device("cpu"), step=120)
    assert [r["step"] for r in tools.read_machine_records(tmp_path)] == [40, 80, 120]
    assert (tmp_path / tools.MACHINE_RECORD).read_bytes().count(b"\n") == 4  # no blank lines
    assert tools.read_machine_records(tmp_path / "elsewhere") == []


# --------------------------------------------------------------------------- real runs


def _check_finished(logdir, frames):
    marker = tools.read_done_marker(logdir)
    assert marker is not None and marker["frames"] == frames and marker["reason"] == "steps", (
        logdir / "run.log"
    ).read_text()[-3000:]


@pytest.mark.slow
def test_local_backend_runs_two_tiny_runs_in_parallel(tmp_path, capsys):
    code = rx.main([*TINY_MAZE, "--seeds", "2", "--workers", "2", "--root", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "2 runs, 2 at a time, 1 thread(s) each" in out and "2 done, 0 failed, 0 skipped" in out
    lines = out.splitlines()
    first_end = next(i for i, line in enumerate(lines) if line.startswith("[1/2]"))
    assert sum(line.startswith("start") for line in lines[:first_end]) == 2  # both ran at once
    for seed in (0, 409):
        logdir = tmp_path / "maze_porosity_small" / "maze_p0.8" / "dreamer" / str(seed)
        _check_finished(logdir, 300)
        assert (logdir / "checkpoint.pt").exists() and (logdir / "metrics.jsonl").exists()
    # Again: both finished, so both are skipped.
    assert rx.main([*TINY_MAZE, "--seeds", "2", "--workers", "2", "--root", str(tmp_path)]) == 0
    assert "0 done, 0 failed, 2 skipped" in capsys.readouterr().out


@pytest.mark.slow
def test_an_interrupted_run_resumes_where_it_stopped(tmp_path):
    cmd = [
        sys.executable,
        "scripts/run_experiments.py",
        *TINY_MAZE,
        "--seeds",
        "1",
        "--root",
        str(tmp_path),
        "--set",
        "checkpoint_every=50",
        "--steps",
        "600",
    ]  # 600: time to stop it before it ends
    logdir = tmp_path / "maze_porosity_small" / "maze_p0.8" / "dreamer" / "0"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    runner = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 300
    while time.time() < deadline and not (logdir / "checkpoint.pt").exists():
        assert runner.poll() is None, runner.stdout.read()
        time.sleep(0.2)
    runner.send_signal(signal.SIGTERM)  # the runner sends it on; dreamer.py checkpoints and exits
    out, _ = runner.communicate(timeout=300)
    assert runner.returncode == 130 and "1 interrupted" in out, out
    assert tools.read_done_marker(logdir) is None
    import torch

    stopped_at = torch.load(logdir / "checkpoint.pt", weights_only=False)["counters"]["step"]
    assert 0 < stopped_at < 600
    result = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0 and "1 done, 0 failed" in result.stdout, result.stdout
    log = (logdir / "run.log").read_text()
    assert log.count("=== ") == 2 and f"Resuming {logdir} at step {stopped_at}" in log
    _check_finished(logdir, 600)


@pytest.mark.slow
def test_ray_backend_runs_two_tiny_runs(tmp_path, capsys):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, num_gpus=0, include_dashboard=False, log_to_driver=False)
    try:
        code = rx.main([*TINY_MAZE, "--seeds", "2", "--backend", "ray", "--root", str(tmp_path)])
    finally:
        ray.shutdown()
    out = capsys.readouterr().out
    assert code == 0, out
    assert "submitted 2 Ray tasks (1 CPU, 0 GPU each, up to 3 retries" in out and "2 done, 0 failed" in out
    for seed in (0, 409):
        _check_finished(tmp_path / "maze_porosity_small" / "maze_p0.8" / "dreamer" / str(seed), 300)


def _children_of(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (Linux /proc), and theirs."""
    found = []
    for stat in pathlib.Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return False
    return fields[0] != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_runner_killed_with_sigkill_takes_its_runs_with_it_and_the_rerun_resumes_both(tmp_path):
    cmd = [
        sys.executable,
        "scripts/run_experiments.py",
        *TINY_MAZE,
        "--seeds",
        "2",
        "--workers",
        "2",
        "--root",
        str(tmp_path),
        "--set",
        "checkpoint_every=50",
        "--steps",
        "600",
    ]
    logdirs = [tmp_path / "maze_porosity_small" / "maze_p0.8" / "dreamer" / seed for seed in ("0", "409")]
    runner = subprocess.Popen(
        cmd, cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 300
    while time.time() < deadline and not all((d / "checkpoint.pt").exists() for d in logdirs):
        assert runner.poll() is None
        time.sleep(0.2)
    children = _children_of(runner.pid)
    assert len(children) == 2
    runner.kill()  # no handler runs: only the death signal can reach them
    runner.wait()
    deadline = time.time() + 60
    while time.time() < deadline and any(_alive(pid) for pid in children):
        time.sleep(0.2)
    assert not any(_alive(pid) for pid in children), "a run kept training after its runner died"
    import torch

    stopped = [torch.load(d / "checkpoint.pt", weights_only=False)["counters"]["step"] for d in logdirs]
    assert all(0 < step < 600 for step in stopped)
    result = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0 and "2 done, 0 failed" in result.stdout, result.stdout + result.stderr
    for logdir, step in zip(logdirs, stopped):
        log = (logdir / "run.log").read_text()
        assert "Resuming" in log and "lock" not in log.split("=== ")[-1].lower()
        _check_finished(logdir, 600)


@pytest.mark.slow
def test_ray_retries_a_run_whose_worker_was_killed_and_the_retry_resumes(tmp_path, capsys):
    """SIGKILL the Ray worker process that runs the task (after the run's first checkpoint): Ray
    reruns the task, the run resumes from its checkpoint, every episode finished before the kill is
    still in train_eps/, and the summary counts one retry."""
    ray = pytest.importorskip("ray")
    import threading

    logdir = tmp_path / "maze_porosity_small" / "maze_p0.8" / "dreamer" / "0"
    before: dict = {}

    def kill_the_worker_after_a_checkpoint():
        deadline = time.time() + 300
        while time.time() < deadline and not (logdir / "checkpoint.pt").exists():
            time.sleep(0.2)
        time.sleep(1.0)
        before["episodes"] = sorted(p.name for p in (logdir / "train_eps").glob("*.npz"))
        run_pids = [
            int(p.name)
            for p in pathlib.Path("/proc").glob("[0-9]*")
            if str(logdir) in _cmdline(int(p.name)) and "dreamer.py" in _cmdline(int(p.name))
        ]
        assert len(run_pids) == 1, run_pids
        worker = int(pathlib.Path(f"/proc/{run_pids[0]}/stat").read_text().rsplit(")", 1)[1].split()[1])
        before["step"] = __import__("torch").load(logdir / "checkpoint.pt", weights_only=False)["counters"]["step"]
        os.kill(worker, signal.SIGKILL)
        before["killed"] = worker

    ray.init(num_cpus=2, num_gpus=0, include_dashboard=False, log_to_driver=False)
    killer = threading.Thread(target=kill_the_worker_after_a_checkpoint, daemon=True)
    killer.start()
    try:
        code = rx.main(
            [
                *TINY_MAZE,
                "--seeds",
                "1",
                "--backend",
                "ray",
                "--root",
                str(tmp_path),
                "--set",
                "checkpoint_every=50",
                "--steps",
                "600",
            ]
        )
    finally:
        ray.shutdown()
    killer.join(timeout=5)
    out = capsys.readouterr().out
    assert "killed" in before, "the worker was never killed"
    assert code == 0 and "1 done, 0 failed" in out and "1 Ray retry" in out, out
    log = (logdir / "run.log").read_text()
    assert log.count("=== ") == 2 and f"Resuming {logdir} at step" in log
    resumed_at = int(log.split(f"Resuming {logdir} at step ")[1].split()[0].rstrip(",:"))
    assert resumed_at >= before["step"] > 0
    after = {p.name for p in (logdir / "train_eps").glob("*.npz")}
    assert set(before["episodes"]) <= after
    _check_finished(logdir, 600)


def _cmdline(pid: int) -> str:
    try:
        return pathlib.Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ")
    except OSError:
        return ""


@pytest.mark.slow
def test_ray_refuses_a_root_a_worker_does_not_see_in_one_line(tmp_path, capsys, monkeypatch):
    """A worker that sees another folder at --root's path (here: its probe looks elsewhere, as a
    node without the shared mount would) -> one line, exit 2, nothing submitted."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=1, num_gpus=0, include_dashboard=False, log_to_driver=False)
    real = rx.probe_root
    monkeypatch.setattr(rx, "probe_root", lambda root, token: real(root + "_elsewhere", token))
    try:
        code = rx.main([*TINY_MAZE, "--seeds", "1", "--backend", "ray", "--root", str(tmp_path)])
    finally:
        ray.shutdown()
    captured = capsys.readouterr()
    assert (
        code == 2
        and "is not the driver's folder on Ray node(s)" in captured.err
        and "nothing was submitted" in captured.err
    )
    assert "submitted" not in captured.out
    assert not (tmp_path / "maze_porosity_small").exists()
    assert not list(tmp_path.glob(".root_probe_*"))  # the token is cleaned up
