"""scripts/headline.py: the maze campaigns' headline numbers, by hand on synthetic metrics."""

import json
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "scripts"))

import headline  # noqa: E402


def write_run(root, method, seed, rows, prefill=100):
    run = root / "maze_cpu" / "maze_p0.4" / method / str(seed)
    run.mkdir(parents=True)
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (run / "config.yaml").write_text(f"prefill: {prefill}\ntask: maze\n")


def episode(step, coverage, length=300.0, **extra):
    return dict(
        step=step,
        episode_length=length,
        map_coverage=coverage,
        visited_fraction=coverage,
        boxes_found=1.0,
        episode_return=-length,
        **extra,
    )


def test_final_window_ratios_random_rows_and_planner_metrics_by_hand(tmp_path):
    # dreamer: one prefill episode (step 100, coverage 0.1), then 19 at 0.2: the last 10% of 20
    # episodes is the last two, 0.2; seed 1 the same at 0.4 -> mean 0.3, SEM 0.1
    for seed, cov in ((0, 0.2), (1, 0.4)):
        write_run(tmp_path, "dreamer", seed, [episode(100, 0.1)] + [episode(100 + 50 * i, cov) for i in range(1, 20)])
    # plan: 20 episodes at 0.45, replan rate 0.5 for the first five and 0.1 for the last five; the
    # meta-critic's explained variance -1 in its first 10% of logs, 0.5 in its last; one log of
    # 100 frames at 10 fps (10 s) with 20 planning calls of 0.1 s: a planner share of 0.2
    rows = [
        episode(
            100 + 50 * i,
            0.45,
            plan_replan_rate=0.5 if i < 5 else (0.1 if i >= 15 else 0.3),
            plan_length_mean=2.0 if i < 5 else 4.0,
        )
        for i in range(20)
    ]
    rows += [
        dict(step=1100 + 10 * i, meta_explained_variance=-1.0 if i == 0 else (0.5 if i == 9 else 0.0))
        for i in range(10)
    ]
    rows += [dict(step=2000, fps=10.0), dict(step=2100, fps=10.0, plan_calls=20.0, plan_latency_median=0.1)]
    rows.sort(key=lambda r: r["step"])
    write_run(tmp_path, "plan", 0, rows)
    groups = headline.collect(tmp_path)
    dreamer = groups[("maze_p0.4", "dreamer")]
    assert [s["map_coverage"] for s in dreamer] == pytest.approx([0.2, 0.4])
    assert [s["map_coverage"] for s in groups[("maze_p0.4", "random (prefill episodes)")]] == pytest.approx([0.1, 0.1])
    plan = groups[("maze_p0.4", "plan")][0]
    assert plan["replan_rate_start"] == pytest.approx(0.5) and plan["replan_rate_end"] == pytest.approx(0.1)
    assert plan["plan_length_start"] == 2.0 and plan["plan_length_end"] == 4.0
    assert plan["meta_ev_start"] == -1.0 and plan["meta_ev_end"] == 0.5
    assert plan["planner_share"] == pytest.approx(0.2)
    assert headline.ratio(groups, "maze_p0.4", "plan", "map_coverage", "dreamer") == pytest.approx(0.45 / 0.3)
    assert "success" not in plan  # these rows log no success: the column stays n/a, not 0
    text = headline.table(groups, ["map_coverage", "planner_share"], "dreamer")
    assert "| maze_p0.4 | dreamer | 2 | 0.3 +- 0.1 | n/a | 1.00 | 1.00 | n/a |" in text
    assert "| maze_p0.4 | plan | 1 | 0.45 (1 seed) | 0.2 (1 seed) | 1.50 | 1.00 | n/a |" in text


def test_success_is_the_share_of_finished_mazes_in_the_final_window(tmp_path):
    # 30 episodes: the last 10% is the last three, of which two finished the maze -> 2/3
    flags = [0.0] * 27 + [1.0, 0.0, 1.0]
    write_run(tmp_path, "dreamer", 0, [episode(100 + 50 * i, 0.3, success=f) for i, f in enumerate(flags)])
    seed = headline.collect(tmp_path)[("maze_p0.4", "dreamer")][0]
    assert seed["success"] == pytest.approx(2 / 3)


def test_common_steps_cuts_every_final_window_at_the_shortest_run(tmp_path):
    # dreamer ran to step 1000 and covers 0.2 until step 500, 0.6 after; plan was stopped at 500
    write_run(tmp_path, "dreamer", 0, [episode(s, 0.2 if s <= 500 else 0.6) for s in range(100, 1001, 50)])
    write_run(tmp_path, "plan", 0, [episode(s, 0.3) for s in range(100, 501, 50)])
    own = headline.collect(tmp_path)[("maze_p0.4", "dreamer")][0]
    common = headline.collect(tmp_path, common_steps=True)[("maze_p0.4", "dreamer")][0]
    assert own["map_coverage"] == pytest.approx(0.6) and own["until_step"] == 1000
    assert common["map_coverage"] == pytest.approx(0.2) and common["until_step"] == 500


def test_until_cuts_at_a_step_and_names_the_runs_that_stopped_before_it(tmp_path, capsys):
    # dreamer 0 and plan 0 ran to 1000 (coverage 0.2 until step 700, then 0.6 / 0.9); plan 1 stopped at 500
    write_run(tmp_path, "dreamer", 0, [episode(s, 0.2 if s <= 700 else 0.6) for s in range(100, 1001, 50)])
    write_run(tmp_path, "plan", 0, [episode(s, 0.2 if s <= 700 else 0.9) for s in range(100, 1001, 50)])
    write_run(tmp_path, "plan", 1, [episode(s, 0.3) for s in range(100, 501, 50)])
    left_out = []
    groups = headline.collect(tmp_path, until_step=700, left_out=left_out)
    assert [s["until_step"] for s in groups[("maze_p0.4", "plan")]] == [700]  # plan/1 is not in it
    assert groups[("maze_p0.4", "plan")][0]["map_coverage"] == pytest.approx(0.2)
    assert left_out == ["maze_p0.4/plan/1 (last episode at step 500)"]
    assert headline.main([str(tmp_path), "--until", "700"]) == 0
    assert "Left out (stopped before step 700): maze_p0.4/plan/1 (last episode at step 500)." in capsys.readouterr().out
    with pytest.raises(SystemExit):
        headline.main([str(tmp_path), "--until", "700", "--common_steps"])


def test_eval_columns_average_the_last_four_evaluations_up_to_the_window_end(tmp_path):
    # evaluations every 100 steps at coverage step / 1000 (0.1 ... 1.0); success 1 at step 700 only.
    # Up to step 800 the last four are 500-800: coverage 0.65, success 0.25. The other seed's
    # evaluations lack eval_success, so that column stays n/a for it, not 0
    evals = [dict(step=s, eval_map_coverage=s / 1000, eval_success=float(s == 700)) for s in range(100, 1001, 100)]
    rows = sorted([episode(s, 0.3) for s in range(50, 1001, 50)] + evals, key=lambda r: r["step"])
    write_run(tmp_path, "plan", 0, rows)
    write_run(
        tmp_path,
        "dreamer",
        0,
        [episode(s, 0.3) for s in range(50, 1001, 50)]
        + [dict(step=s, eval_map_coverage=0.5) for s in range(100, 1001, 100)],
    )
    groups = headline.collect(tmp_path, until_step=800)
    plan, dreamer = groups[("maze_p0.4", "plan")][0], groups[("maze_p0.4", "dreamer")][0]
    assert plan["eval_map_coverage"] == pytest.approx(0.65) and plan["eval_success"] == pytest.approx(0.25)
    assert dreamer["eval_map_coverage"] == 0.5 and "eval_success" not in dreamer
    assert headline.ratio(groups, "maze_p0.4", "plan", "eval_map_coverage", "dreamer") == pytest.approx(1.3)
    full = headline.collect(tmp_path)[("maze_p0.4", "plan")][0]
    assert full["eval_map_coverage"] == pytest.approx(0.85)  # 700-1000


def test_a_root_without_runs_is_a_one_line_error(tmp_path, capsys):
    assert headline.main([str(tmp_path)]) == 2
    assert "no <experiment>/<task>/<method>/<seed>/metrics.jsonl" in capsys.readouterr().err
