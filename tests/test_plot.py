"""scripts/plot.py: the statistics against hand-computed values (and rliable), and a figure set
drawn from synthetic run directories."""

import csv
import importlib.util
import json
import math
import pathlib
import sys

import numpy as np
import pytest

pytest.importorskip("matplotlib")

_PATH = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "plot.py"
_SPEC = importlib.util.spec_from_file_location("plot_script", _PATH)
plot = importlib.util.module_from_spec(_SPEC)
sys.modules["plot_script"] = plot  # dataclasses look their module up there
_SPEC.loader.exec_module(plot)

needs_rliable = pytest.mark.skipif(plot.rliable_library() is None, reason="rliable is not importable")


# ----------------------------------------------------------------------------- pure math


def test_rolling_mean_hand_computed():
    steps, values = np.array([0.0, 1, 2, 3]), np.array([1.0, 2, 3, 4])
    np.testing.assert_allclose(plot.rolling_mean(steps, values, 1.0), [1.0, 1.5, 2.5, 3.5])
    np.testing.assert_allclose(plot.rolling_mean(steps, values, 0.0), values)
    np.testing.assert_allclose(plot.rolling_mean(steps, values, 10.0), [1.0, 1.5, 2.0, 2.5])
    # irregular steps: the window is in steps, not in points
    steps, values = np.array([0.0, 10, 11, 30]), np.array([4.0, 2, 6, 8])
    np.testing.assert_allclose(plot.rolling_mean(steps, values, 10.0), [4.0, 3.0, 4.0, 8.0])


def test_sem_hand_computed():
    assert plot.sem(np.array([1.0, 3.0])) == pytest.approx(1.0)  # std sqrt(2) / sqrt(2)
    assert plot.sem(np.array([2.0, 4.0, 9.0])) == pytest.approx(math.sqrt(13.0) / math.sqrt(3.0))
    np.testing.assert_allclose(plot.sem(np.array([[1.0, 2.0], [3.0, 6.0]]), axis=0), [1.0, 2.0])
    np.testing.assert_allclose(plot.sem(np.array([[1.0, 3.0], [2.0, 6.0]]), axis=1), [1.0, 2.0])
    assert math.isnan(plot.sem(np.array([5.0])))
    assert np.isnan(plot.sem(np.array([[1.0, 2.0]]), axis=0)).all()


def test_common_grid_and_resample():
    grid = plot.common_grid([np.array([0.0, 5, 10]), np.array([2.0, 8])], points=4)
    np.testing.assert_allclose(grid, [2.0, 4.0, 6.0, 8.0])
    np.testing.assert_allclose(plot.resample(np.array([0.0, 10]), np.array([0.0, 100]), grid), [20, 40, 60, 80])
    out = plot.resample(np.array([3.0, 5]), np.array([1.0, 3]), grid)
    assert np.isnan(out[0]) and out[1] == pytest.approx(2.0) and np.isnan(out[2:]).all()
    assert plot.common_grid([np.array([0.0, 1]), np.array([2.0, 3])], 5).size == 0
    np.testing.assert_allclose(plot.common_grid([np.array([0.0, 4]), np.array([4.0, 9])], 5), [4.0])


def test_final_window_value():
    steps = np.arange(11.0)
    assert plot.final_window_value(steps, steps, 0.1) == pytest.approx(9.5)  # steps 9 and 10
    assert plot.final_window_value(steps, steps, 1.0) == pytest.approx(5.0)
    assert plot.final_window_value(steps, steps, 0.0) == pytest.approx(10.0)
    # the last point of the rolling mean over the same window is the same number
    values = np.sin(steps)
    assert plot.rolling_mean(steps, values, 0.3 * 10)[-1] == pytest.approx(plot.final_window_value(steps, values, 0.3))


def test_iqm_hand_computed():
    assert plot.iqm(np.arange(1.0, 9.0)) == pytest.approx(4.5)  # cut 2 each side: mean(3, 4, 5, 6)
    assert plot.iqm(np.array([1.0, 2, 3, 100, -50])) == pytest.approx(2.0)  # cut 1 each side
    assert plot.iqm(np.array([1.0, 3.0])) == pytest.approx(2.0)  # nothing to cut
    np.testing.assert_allclose(plot.iqm(np.array([[1.0, 10], [2, 20], [3, 30], [100, 0]]), axis=0), [2.5, 15.0])


@needs_rliable
def test_iqm_matches_rliable():
    from rliable import metrics

    scores = np.random.RandomState(3).standard_normal((7, 5)) * 10
    assert plot.iqm(scores) == pytest.approx(metrics.aggregate_iqm(scores))
    for column in range(scores.shape[1]):
        assert plot.iqm(scores, axis=0)[column] == pytest.approx(metrics.aggregate_iqm(scores[:, column]))


@needs_rliable
def test_iqm_interval_brackets_the_point_and_is_reproducible():
    scores = np.random.RandomState(0).uniform(size=(5, 3))
    center, low, high = plot.iqm_interval(scores, reps=300, seed=1)
    np.testing.assert_allclose(center, plot.iqm(scores, axis=0))
    assert (low <= center).all() and (center <= high).all() and (low < high).all()
    again = plot.iqm_interval(scores, reps=300, seed=1)
    np.testing.assert_allclose(again[1], low)
    np.testing.assert_allclose(again[2], high)


# ----------------------------------------------------------------------------- runs


def write_run(root: pathlib.Path, experiment, task, method, seed, lines, config: str | None = None) -> pathlib.Path:
    run = root / experiment / task / method / str(seed)
    run.mkdir(parents=True)
    (run / "metrics.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    if config is not None:
        (run / "config.yaml").write_text(config)
    return run


def test_read_metrics_drops_what_a_resumed_run_rewrote(tmp_path):
    path = tmp_path / "metrics.jsonl"
    lines = [
        {"step": 0, "a": 1},
        {"step": 10, "a": 2},
        {"step": 20, "a": 3},
        {"step": 10, "a": 20},
        {"step": 30, "a": 4},
    ]
    path.write_text("".join(json.dumps(line) + "\n" for line in lines) + '{"step": 40, "a"')  # cut last line
    records = plot.read_metrics(path)
    assert [(r["step"], r["a"]) for r in records] == [(0, 1), (10, 20), (30, 4)]
    steps, values = plot.to_series(records + [{"step": 35, "b": 1.0, "a": float("nan")}])["a"]
    np.testing.assert_allclose(steps, [0, 10, 30])
    np.testing.assert_allclose(values, [1, 20, 4])


def test_labels_from_any_root_level_and_porosity_from_config(tmp_path):
    episode = [{"step": 100, "episode_length": 50.0}]
    write_run(tmp_path, "mazes", "maze_p0.25", "plan", 0, episode)
    write_run(
        tmp_path, "mazes", "maze", "plan", 1, episode, config="task: maze\nmaze:\n  porosity: 0.75\n  num_rows: 8\n"
    )
    both = {("mazes", "maze_p0.25", "plan", "0"), ("mazes", "maze", "plan", "1")}
    # the same labels whether the root is above the experiment, the experiment or one run itself
    for root, expected in (
        (tmp_path, both),
        (tmp_path / "mazes", both),
        (tmp_path / "mazes" / "maze_p0.25" / "plan" / "0", {("mazes", "maze_p0.25", "plan", "0")}),
    ):
        runs = plot.find_runs([str(root)])
        assert {(r.experiment, r.task, r.method, r.seed) for r in runs} == expected, root
    runs = {r.task: r for r in plot.find_runs([str(tmp_path)])}
    assert runs["maze_p0.25"].porosity == 0.25 and runs["maze"].porosity == 0.75
    assert runs["maze"].suite == "maze"
    assert plot.porosity_of("maze_p0", {}) == 0.0 and plot.porosity_of("maze", {}) is None


def test_which_experiments_are_ablations():
    def runs(experiment, *methods):
        return [plot.Run(pathlib.Path("."), experiment, "t", m, "0", "dmc", None, {}) for m in methods]

    assert plot.is_ablation(runs("ablate_mpc", "dreamer", "plan"))
    assert plot.is_ablation(runs("sweep_choices_small", "plan"))
    assert plot.is_ablation(runs("x", "plan", "plan_N16")) and plot.is_ablation(runs("x", "plan_L4"))
    assert plot.is_ablation(runs("x", "dreamer", "meta_reward")) and plot.is_ablation(runs("x", "plan_mpc"))
    assert not plot.is_ablation(runs("dmc", "dreamer", "plan", "plan2explore", "ppo"))
    assert not plot.is_ablation(runs("maze_porosity", "plan_Nfoo"))


# ----------------------------------------------------------------------------- the figure set

STEPS = range(1000, 10001, 1000)
LENGTH = {"plan": 300.0, "dreamer": 500.0}  # episode_length = LENGTH + 1000 * porosity + 100 * seed


def synthetic_root(root: pathlib.Path) -> None:
    """maze: 2 porosities x 2 methods x 2 seeds, constant episode lengths (so every rolling mean
    is the constant), planner metrics for `plan`; plus a Crafter run and an MPC ablation."""
    for porosity in (0.0, 0.5):
        for method in LENGTH:
            for seed in (0, 1):
                lines = []
                for step in STEPS:
                    episode = {
                        "step": step,
                        "episode_return": step / 1000.0 + seed,
                        "episodes": step / 1000.0,
                        "episode_length": LENGTH[method] + 1000 * porosity + 100 * seed,
                    }
                    if method == "plan":
                        episode.update(
                            plan_replan_prob_mean=0.5 + 0.1 * seed,
                            plan_replan_prob_std=0.1,
                            plan_replan_prob_max=1.0,
                            plan_length_mean=2.0 + seed,
                            plan_length_std=1.0,
                            plan_length_max=8.0,
                        )
                    lines += [episode, {"step": step, "fps": 30.0, "plan_latency_median": 0.05}]
                write_run(root, "maze", f"maze_p{porosity:g}", method, seed, lines)  # maze_p0, maze_p0.5
    for method in ("plan", "dreamer"):
        for seed in (0, 1):
            lines = [
                {
                    "step": s,
                    "episode_return": s / 1e3,
                    "crafter_score": 1.0 + seed,
                    "log_achievement_collect_wood": 2.0,
                    "success_rate_collect_wood": 50.0 + seed,
                    "success_rate_place_table": 10.0,
                }
                for s in STEPS
            ]
            write_run(root, "crafter", "crafter_reward", method, seed, lines)
    for method in ("plan", "plan_mpc"):
        for seed in (0, 1):
            write_run(
                root,
                "variants",
                "maze_p0.5",
                method,
                seed,
                [{"step": s, "episode_length": 800.0 + seed} for s in STEPS],
            )


def read_csv(path: pathlib.Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    synthetic_root(root)
    out = tmp_path_factory.mktemp("figures")
    assert plot.main([str(root), "--out", str(out), "--points", "11", "--reps", "200"]) == 0
    return out


def test_the_figures_are_written_and_not_blank(figures):
    import matplotlib.image

    expected = [
        "curves_maze",
        "maze_porosity_maze",
        "replan_prob_maze",
        "plan_length_maze",
        "curves_crafter",
        "crafter_crafter",
        "crafter_success_rates_crafter_crafter_reward",
        "crafter_achievement_counts_crafter_crafter_reward",
        "curves_variants",
        "ablations",
    ]
    for name in expected:
        png = figures / f"{name}.png"
        assert png.stat().st_size > 10_000, name
        pixels = matplotlib.image.imread(png)
        assert pixels[..., :3].std() > 0.05, name  # more than a blank canvas
        assert read_csv(figures / f"{name}.csv"), name
    # nobody logged these: skipped, not drawn
    assert not (figures / "eval_maze.png").exists()
    assert not (figures / "replan_prob_crafter.png").exists()


def test_curves_csv_holds_mean_and_sem_of_the_seeds(figures):
    rows = [r for r in read_csv(figures / "curves_maze.csv") if r["task"] == "maze_p0.5" and r["method"] == "dreamer"]
    assert len(rows) == 11 and {r["metric"] for r in rows} == {"episode_length"}
    # seeds: 1000 and 1100 -> mean 1050, SEM std(ddof=1)/sqrt(2) = 50
    for row in rows:
        assert float(row["y"]) == pytest.approx(1050.0)
        assert float(row["low"]) == pytest.approx(1000.0) and float(row["high"]) == pytest.approx(1100.0)
        assert row["seed"] == "aggregate" and row["n_seeds"] == "2" and row["band"] == "+-1 SEM"
    xs = [float(r["x"]) for r in rows]
    assert xs[0] == pytest.approx(1000.0) and xs[-1] == pytest.approx(10000.0)


def test_porosity_csv_has_seeds_and_aggregates(figures):
    rows = read_csv(figures / "maze_porosity_maze.csv")
    aggregate = {(r["method"], float(r["x"])): r for r in rows if r["seed"] == "aggregate"}
    assert set(aggregate) == {(m, p) for m in LENGTH for p in (0.0, 0.5)}
    for (method, porosity), row in aggregate.items():
        mean = LENGTH[method] + 1000 * porosity + 50
        assert float(row["y"]) == pytest.approx(mean)
        assert float(row["high"]) - float(row["y"]) == pytest.approx(50.0)  # SEM of two seeds 100 apart
    seeds = [r for r in rows if r["seed"] in ("0", "1")]
    assert len(seeds) == 8 and all(r["stat"] == "final_window_mean" for r in seeds)


def test_planner_csv_mean_std_band_and_max(figures):
    rows = read_csv(figures / "replan_prob_maze.csv")
    assert {r["method"] for r in rows} == {"plan"}  # dreamer logs no planner metrics
    means = [r for r in rows if r["metric"] == "plan_replan_prob_mean"]
    assert means and all(float(r["y"]) == pytest.approx(0.55) for r in means)  # seeds 0.5 and 0.6
    assert all(float(r["low"]) == pytest.approx(0.45) and float(r["high"]) == pytest.approx(0.65) for r in means)
    maxima = [r for r in rows if r["metric"] == "plan_replan_prob_max"]
    assert maxima and all(float(r["y"]) == pytest.approx(1.0) for r in maxima)
    lengths = [r for r in read_csv(figures / "plan_length_maze.csv") if r["metric"] == "plan_length_mean"]
    assert lengths and all(float(r["y"]) == pytest.approx(2.5) for r in lengths)  # seeds 2 and 3


def test_ablations_take_only_ablation_experiments(figures):
    rows = read_csv(figures / "ablations.csv")
    assert {r["experiment"] for r in rows} == {"variants"}  # by its plan_mpc method
    assert {r["method"] for r in rows} == {"plan", "plan_mpc"}


def test_final_table_markdown_and_csv(figures):
    markdown = (figures / "final_table.md").read_text()
    assert "| maze | maze_p0.5 | episode_length | dreamer | 2 | 1050 ± 50 |" in markdown
    assert "plan_mpc" in markdown and "crafter_score" in markdown
    rows = read_csv(figures / "final_table.csv")
    row = next(
        r
        for r in rows
        if (r["experiment"], r["task"], r["method"], r["metric"]) == ("maze", "maze_p0", "plan", "episode_length")
    )
    assert float(row["mean"]) == pytest.approx(350.0) and float(row["sem"]) == pytest.approx(50.0)
    assert row["seeds"] == "0 1"
    if plot.rliable_library() is not None:
        assert float(row["iqm"]) == pytest.approx(350.0)  # IQM of two values is their mean
        assert float(row["iqm_low"]) <= 350.0 <= float(row["iqm_high"])


def test_common_steps_ends_every_final_window_where_the_shortest_run_ends(tmp_path):
    # dreamer ran 1000 steps, plan was stopped by a time budget at 500: plan's value is 1 throughout,
    # dreamer's is 1 up to step 500 and 9 after, so only an equal-steps final window shows them equal
    steps = list(range(0, 1001, 50))
    write_run(
        tmp_path,
        "maze",
        "maze_p0.4",
        "dreamer",
        0,
        [{"step": s, "episode_length": 1.0 if s <= 500 else 9.0} for s in steps],
    )
    write_run(tmp_path, "maze", "maze_p0.4", "plan", 0, [{"step": s, "episode_length": 1.0} for s in steps if s <= 500])
    own, common = tmp_path / "own", tmp_path / "common"
    assert plot.main([str(tmp_path / "maze"), "--out", str(own), "--points", "5"]) == 0
    assert plot.main([str(tmp_path / "maze"), "--out", str(common), "--points", "5", "--common_steps"]) == 0
    pick = lambda out, method: next(
        r for r in read_csv(out / "final_table.csv") if r["method"] == method and r["metric"] == "episode_length"
    )
    assert float(pick(own, "dreamer")["mean"]) == 9.0 and float(pick(own, "dreamer")["until_step"]) == 1000
    # the last 10% of 0..500: steps 450 and 500
    assert float(pick(common, "dreamer")["mean"]) == 1.0 and float(pick(common, "dreamer")["until_step"]) == 500
    assert float(pick(common, "plan")["mean"]) == 1.0
    assert "up to the step every run of its task reached" in (common / "final_table.md").read_text()


@needs_rliable
def test_iqm_curves(tmp_path):
    synthetic_root(tmp_path / "runs")
    out = tmp_path / "out"
    assert (
        plot.main([str(tmp_path / "runs" / "maze"), "--out", str(out), "--points", "5", "--reps", "100", "--iqm"]) == 0
    )
    rows = [r for r in read_csv(out / "curves_maze.csv") if r["task"] == "maze_p0" and r["method"] == "plan"]
    assert rows and all(r["stat"] == "iqm" and float(r["y"]) == pytest.approx(350.0) for r in rows)
    assert all(300.0 <= float(r["low"]) <= 350.0 <= float(r["high"]) <= 400.0 for r in rows)


def test_sem_flag_widens_the_band(tmp_path):
    write_run(tmp_path, "dmc", "dmc_walker_walk", "plan", 0, [{"step": s, "episode_return": 10.0} for s in STEPS])
    write_run(tmp_path, "dmc", "dmc_walker_walk", "plan", 1, [{"step": s, "episode_return": 30.0} for s in STEPS])
    out = tmp_path / "out"
    assert plot.main([str(tmp_path), "--out", str(out), "--points", "3", "--sem", "2"]) == 0
    rows = read_csv(out / "curves_dmc.csv")
    assert len(rows) == 3  # --points 3
    # mean 20, SEM 10: --sem 2 draws 20 +- 20
    assert all(float(r["low"]) == pytest.approx(0.0) and float(r["high"]) == pytest.approx(40.0) for r in rows)


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize("case", ["missing", "empty", "no_metrics"])
def test_bad_roots_exit_2_with_one_line(tmp_path, capsys, case):
    root = tmp_path / "runs"
    if case != "missing":
        root.mkdir()
    if case == "no_metrics":
        (root / "metrics.jsonl").write_text("\n")
    assert plot.main([str(root), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("plot.py: error:") and "\n" not in err and str(root) in err
