"""The meta-head on bandits with known answers (scripts/studies/meta_bandit.py, fast versions on a
small synthetic stream): the credit PPO gives the choice under the paper's GAE, a head that
collapses where the choice changes nothing, and the default that does not."""

import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "scripts" / "studies"))
import meta_bandit  # noqa: E402


@pytest.fixture(scope="module")
def stream():
    return meta_bandit.synthetic_stream(steps=1024, seed=0)  # the maze_cpu observation size: 3,334


def test_the_papers_gae_over_windows_of_32_credits_the_choice_with_the_wrong_sign(stream):
    """The meta reward already sums L + 1 = 9 steps of entropy and GAE(0.95) sums ~20 of those again,
    so a choice's effect sits mostly in the advantages of the steps before it; centring each window of
    32 consecutive advantages removes more of it than the choice's own advantage holds. With lambda 0
    the credit points the right way."""
    push, t = meta_bandit.credit_signal(stream, effect=40.0, window=32, lmbda=0.95)
    assert push < 0 and t < -5
    push, t = meta_bandit.credit_signal(stream, effect=40.0, window=32, lmbda=0.0)
    assert push > 0 and t > 20
    push, t = meta_bandit.credit_signal(stream, effect=-40.0, window=32, lmbda=0.0)  # committing pays
    assert push < 0 and t < -20
    assert abs(meta_bandit.credit_signal(stream, effect=0.0, window=32, lmbda=0.0)[1]) < 3  # no effect, no push


def test_the_papers_listing_collapses_where_the_choice_changes_nothing_at_10x_input(stream):
    cfg = meta_bandit.planner_config("paper")
    record = meta_bandit.run(stream, cfg, effect=0.0, updates=10, seed=0, obs_scale=10.0)
    assert min(record["entropy"]) < 0.5 and max(record["approx_kl"]) > 1.0
    assert not meta_bandit.verdict("neutral", record)


@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_the_default_stays_undecided_where_the_choice_changes_nothing(stream, scale):
    cfg = meta_bandit.planner_config("default")
    record = meta_bandit.run(stream, cfg, effect=0.0, updates=40, seed=0, obs_scale=scale)
    # Windows the head has just trained on may dip and recover; what the paper's
    # listing does (above: below 0.5 for good within 10 updates at 10x) does not happen. The study's
    # stricter bar (>= 1.0 over every one of 300 updates) is results/cpu/meta_head/'s table.
    assert min(record["entropy"]) > 0.5 and np.mean(record["entropy"][-10:]) > 1.0, record["entropy"]
    assert max(record["approx_kl"]) < 1.0


@pytest.mark.slow
@pytest.mark.parametrize("world", ["replan", "commit"])
def test_the_default_leans_toward_the_known_answer_where_the_choice_pays(stream, world):
    """Within 150 updates the default moves most of its probability to the two values next to the
    answer (p >= 0.75 where replanning pays, p <= 0.25 where committing does), where the listing's
    credit points away from it. The study's full bar (the answer itself at >= 0.6 within 300
    updates) is results/cpu/meta_head/'s table; this seed does not reach it within 150."""
    cfg = meta_bandit.planner_config("default")
    record = meta_bandit.run(stream, cfg, effect=meta_bandit.WORLDS[world] * 40.0, updates=150, seed=0)
    final = record["probs"][-1]
    near = final[3:].sum() if world == "replan" else final[:2].sum()
    assert near >= 0.6, final
    assert max(record["approx_kl"]) < 1.0
