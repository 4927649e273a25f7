"""scripts/cpu's tools: the no-learning probes (the forward reflex, the floor the sizing bar is read
against, results/cpu/sizing.md) on a real maze_cpu-sized MiniWorld maze, and the run comparison."""

from __future__ import annotations

import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "scripts" / "cpu"))
import random_probe  # noqa: E402


@pytest.fixture(scope="module")
def env():
    args = random_probe.parser().parse_args(["--forward", "0.3", "--turn", "30", "--range", "3.75", "--baseline", "-1"])
    maze = random_probe.make_env(args)
    yield maze
    maze.close()


def run_episode(env, seed, act):
    env.reset(seed=seed)
    actions, done = [], False
    while not done:
        action = act()
        actions.append(action)
        _, _, term, trunc, info = env.step(action)
        done = term or trunc
    return np.array(actions), info["episode_log"]["map_coverage"]


def test_reflex_walks_ahead_turns_only_when_stopped_and_covers_more_than_random(env):
    rng = np.random.default_rng(0)
    reflex = random_probe.ForwardReflex(env, rng)
    reflex_coverage, random_coverage = [], []
    for seed in range(4):
        reflex.reset()
        actions, coverage = run_episode(env, seed, reflex)
        reflex_coverage.append(coverage)
        turning = actions[:, 2] != 0
        assert set(map(tuple, actions[~turning])) == {(1.0, 0.0, 0.0)}  # full steps ahead otherwise
        # a turn lasts 1-3 steps and then it walks again: a turn, which moves nothing, never counts
        # as being stopped by a wall (it would turn forever in place)
        runs = np.diff(np.flatnonzero(np.diff(np.r_[0, turning.astype(int), 0])))[::2]
        assert runs.max() <= 3 and turning.mean() < 0.5
        _, coverage = run_episode(env, seed, lambda: rng.uniform(-1, 1, 3))
        random_coverage.append(coverage)
    assert np.mean(reflex_coverage) > 1.5 * np.mean(random_coverage)


def test_same_run_finds_equal_trainings_and_names_what_differs(tmp_path):
    """scripts/cpu/same_run.py: equal values -> 0 differ (speed metrics ignored), one changed value
    -> that metric and step, compared only up to the last step both logged."""
    import json

    import same_run  # scripts/cpu is on the path (above)

    a = [{"step": 100, "model_loss": 2.5, "fps": 10.0}, {"step": 200, "model_loss": 2.0, "kl": 1.0}]
    b = [
        {"step": 100, "model_loss": 2.5, "fps": 99.0},
        {"step": 200, "model_loss": 2.0, "kl": 1.0},
        {"step": 300, "model_loss": 7.0},
    ]

    def write(name, rows):
        (tmp_path / name).write_text("".join(json.dumps(r) + "\n" for r in rows))
        return str(tmp_path / name)

    assert same_run.main([write("a", a), write("b", b)]) == 0  # step 300 is past a's last
    b[1]["kl"] = 1.5
    count, differ, last = same_run.compare(
        same_run.values(tmp_path / "a"), same_run.values(pathlib.Path(write("b", b)))
    )
    assert (count, differ, last) == (3, [(200.0, "kl")], 200.0)
    assert same_run.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 1


def _meta_checkpoint(path, collapsed: bool, transitions: int = 600, dim: int = 12):
    """A plan run's planner state in miniature: a meta-head (deterministic on p = 0 when ``collapsed``)
    and a buffer of ``transitions`` steps that all chose p = 0, episodes of 300 steps."""
    import torch

    from planner import meta

    torch.manual_seed(0)
    head = meta.MetaHead(dim, 5, 256, 3e-3)  # the config's num_cells: the tool builds that size
    if collapsed:
        with torch.no_grad():
            head.actor.net[-1].weight.zero_()
            # a 45-nat gap, as plan runs' collapsed heads have (48-313): gradients ~1e-20, not exactly 0
            head.actor.net[-1].bias.copy_(torch.tensor([45.0, 0.0, 0.0, 0.0, 0.0]))
    buffer = meta.MetaBuffer(32768, dim, 8, 1.0, 1.0)
    rng = np.random.default_rng(0)
    for t in range(transitions):
        buffer.add(
            torch.as_tensor(rng.standard_normal(dim), dtype=torch.float32),
            0,
            0.0,
            False,
            False,
            float(66 + rng.standard_normal()),
            -1.0,
            (t + 1) % 300 == 0,
        )
    torch.save(
        {
            "planner": {
                "buffer": buffer.state_dict(),
                "meta_head": head.state_dict(),
                "meta_optimizers": head.optimizer_state(),
                "counters": {"updates": 3, "trained_until": 560},
            }
        },
        path,
    )


def test_meta_collapse_windows_shows_a_collapsed_meta_head_cannot_move(tmp_path):
    import meta_collapse

    _meta_checkpoint(tmp_path / "c.pt", collapsed=True)
    out = tmp_path / "w.md"
    meta_collapse.main(["windows", "--checkpoint", str(tmp_path / "c.pt"), "--out", str(out)])
    rows = [line for line in out.read_text().splitlines() if line.startswith("| paper") or line.startswith("| gentle")]
    # all 600 are ready (the done at 599 closes the last sums): blocks 0-31 ... 544-599 (the last
    # reaching to the newest), and the next update's window from trained_until 560 (560-599), per setting
    assert len(rows) == 2 * (600 // 32 + 1)
    assert (
        sum("544-599 | yes |" in row for row in rows) == 2
        and sum("560-599 (the next update's) | yes |" in row for row in rows) == 2
    )
    assert sum("| 288-319 | yes |" in row for row in rows) == 2  # the episode end at 299
    # probability 1 - e^-45 on the stored action: the gradients are ~1e-20, so no update moves it
    assert all(row.endswith("| 0.000 | 0.00 -> 0.00 |") for row in rows)


def test_meta_collapse_bandit_trains_on_the_planners_schedule(tmp_path, capsys):
    import torch

    import meta_collapse
    import tools
    from planner import resolve_config

    cfg = resolve_config(tools.load_config(["maze", "maze_cpu"], []))
    rng = np.random.default_rng(0)
    stream = {
        "obs": torch.as_tensor(rng.standard_normal((600, 12)), dtype=torch.float32),
        "entropy": 66 + rng.standard_normal(600),
        "reward": -np.ones(600),
    }
    rec = meta_collapse.bandit_run(stream, cfg, cfg["lr"], 2, 0.0, 3, 300, seed=0)
    # as Planner.maybe_train: the first update once buffer_minimum transitions have a meta reward
    # (each needs its L later steps), then one every plan_train_every steps
    assert rec["step"][0] == cfg["buffer_minimum"] + cfg["seq_length"]
    assert np.diff(rec["step"]).tolist() == [cfg["plan_train_every"]] * 2
    assert len(rec["approx_kl"]) == 3 and np.isfinite(rec["approx_kl"]).all()
    _meta_checkpoint(tmp_path / "c.pt", collapsed=False)
    meta_collapse.main(
        [
            "bandit",
            "--checkpoint",
            str(tmp_path / "c.pt"),
            "--updates",
            "2",
            "--seeds",
            "1",
            "--effects",
            "0",
            "--return-norm",
            "off",
            "on",
        ]
    )
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| 0 | 1 |")]
    # the paper's settings and the gentle ones, each with the raw and the standardised critic
    assert len(rows) == 4
    assert [row.split(" | ")[2] for row in rows] == ["raw returns"] * 2 + ["standardised returns"] * 2


def test_meta_collapse_refuses_a_checkpoint_without_a_meta_buffer(tmp_path):
    import torch

    import meta_collapse

    torch.save({"planner": {}}, tmp_path / "c.pt")
    with pytest.raises(SystemExit, match="no meta-head buffer"):
        meta_collapse.main(["windows", "--checkpoint", str(tmp_path / "c.pt")])


def test_evaluation_table_pairs_each_policy_with_the_sampled_actor_by_episode(tmp_path):
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "scripts" / "cpu" / "evaluation"))
    import table
    import json

    def write(name, policy, coverage, seed=1000409):
        episodes = [{"map_coverage": c, "boxes_found": 1.0, "success": 0.0} for c in coverage]
        result = {
            "logdir": "/runs/maze_porosity_cpu/maze_p0.4/plan/409",
            "policy": policy,
            "seed": seed,
            "episodes": len(episodes),
            "per_episode": episodes,
        }
        (tmp_path / name).write_text(json.dumps(result))
        return str(tmp_path / name)

    # per episode the planner covers 0.1 and 0.3 more than the sampled actor on the same maze:
    # paired mean 0.2, SEM stdev(0.1, 0.3) / sqrt(2) = 0.1414 / 1.414 = 0.1
    paths = [write("s.json", "sampled actor", [0.2, 0.4]), write("p.json", "planner", [0.3, 0.7])]
    text = table.table(table.load(paths))
    assert "| plan/409 | sampled actor | 2 | 0.300 +- 0.100 | 1.000 +- 0.000 | 0.000 +- 0.000 | 0 |" in text
    assert "| plan/409 | planner | 2 | 0.500 +- 0.200 | 1.000 +- 0.000 | 0.000 +- 0.000 | 0.200 +- 0.100 |" in text
    assert text.index("sampled actor") < text.index("| planner")
    with pytest.raises(SystemExit, match="different env seeds"):  # other mazes cannot pair
        table.load([*paths, write("g.json", "greedy actor", [0.1, 0.1], seed=7)])
