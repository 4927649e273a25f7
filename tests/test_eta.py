"""The run's ETA comes from measured costs (policy steps and updates), never from prefill's speed."""

import pytest

import tools


def test_eta_is_unknown_until_a_policy_step_and_an_update_are_measured():
    eta = tools.RunEta(total_steps=1000, prefill=100, updates_per_step=0.5, pretrain=10, warmup=1)
    assert eta.remaining(50, 0) is None
    assert eta.postfix(50, 0) == "ETA unknown until the first updates"
    eta.add_update(30.0)  # the warm-up update: not counted
    assert eta.remaining(100, 1) is None
    for _ in range(9):
        eta.add_update(2.0)  # the rest of pretrain: 2 s each
    assert eta.remaining(100, 10) is None  # no policy step measured yet
    eta.add_step(5.0)  # the first planning call: not counted
    eta.add_step(0.01)
    eta.add_step(0.03)  # 20 ms per step
    # after step 100 with pretrain done: 900 steps x 0.02 s + 900 x 0.5 updates x 2 s
    assert eta.remaining(100, 10) == pytest.approx(18.0 + 900.0)
    assert eta.postfix(100, 10) == "ETA 15m 18s"
    # during prefill the updates still owed start at prefill, and the unfinished pretrain counts
    assert eta.remaining(40, 0) == pytest.approx(960 * 0.02 + (900 * 0.5 + 10) * 2.0)
    assert eta.whole_run() == pytest.approx(1000 * 0.02 + (900 * 0.5 + 10) * 2.0)


def test_summary_names_the_parts_and_points_a_long_cpu_run_elsewhere():
    eta = tools.RunEta(total_steps=500_000, prefill=2500, updates_per_step=0.5, pretrain=100, warmup=0)
    for _ in range(20):
        eta.add_update(10.0)
    eta.add_step(0.05)
    line = eta.summary("cpu")
    # 248,850 updates x 10 s + 500,000 x 50 ms = 2,513,500 s
    assert "29d 2h 11m" in line and "248,850 updates at 10.00 s" in line and "500,000 env steps at 50 ms" in line
    assert "a GPU (device auto) or a CPU-sized block" in line
    assert "GPU (device auto)" not in eta.summary("cuda")
    short = tools.RunEta(total_steps=100, prefill=10, updates_per_step=0.1, pretrain=0, warmup=0)
    short.add_update(1.0)
    short.add_step(0.1)
    assert "GPU" not in short.summary("cpu") and short.summary("cpu").startswith(
        "estimated wall time of the whole run on this machine: 19s"
    )


@pytest.mark.parametrize(
    "seconds, text", [(0, "0s"), (59.6, "1m 0s"), (75, "1m 15s"), (3725, "1h 2m"), (93784, "1d 2h 3m")]
)
def test_format_duration(seconds, text):
    assert tools.format_duration(seconds) == text


def test_with_a_time_budget_the_eta_says_which_end_comes_first_and_when():
    """A 2 h budget on a run whose steps would take 8.5 h: the bar counts down the budget and names
    the step it will stop near; the summary says the budget ends it first. A budget longer than the
    run changes nothing."""
    eta = tools.RunEta(total_steps=100_000, prefill=1000, updates_per_step=0.125, pretrain=0, warmup=0, budget=7200.0)
    eta.add_update(2.0)
    eta.add_step(0.05)
    # per policy step after prefill: 0.05 s + 0.125 x 2 s = 0.3 s; 99,000 steps left = 29,700 s
    assert eta.remaining(1000, 0) == pytest.approx(29_700.0)
    # 35 min spent at step 1000: 5,100 s of budget left -> 17,000 more steps
    assert eta.postfix(1000, 0, elapsed=2100.0) == "ETA 1h 25m (time budget; ~step 18,000)"
    line = eta.summary("cpu", 1000, 0, elapsed=2100.0)
    assert "the time budget (2h 0m) ends it first, at about step 18,000 of 100,000" in line
    assert "a GPU (device auto)" not in line  # the budget already bounds it
    long = tools.RunEta(total_steps=1000, prefill=100, updates_per_step=0.1, pretrain=0, warmup=0, budget=1e6)
    long.add_update(1.0)
    long.add_step(0.1)
    assert long.postfix(100, 0, elapsed=10.0) == f"ETA {tools.format_duration(long.remaining(100, 0))}"
    assert "time budget" not in long.summary("cpu", 100, 0, 10.0)
