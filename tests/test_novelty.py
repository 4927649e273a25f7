"""Planning with the Plan2Explore ensemble's disagreement (beyond the paper): the three-term plan
score, the disagreement callable dreamer.py hands the planner, which ensemble exists and trains
when, its checkpoint, the config errors, and a tiny maze `plan_p2e` run that trains, logs and
resumes."""

import math

import numpy as np
import pytest
import torch

import dreamer
import exploration
import tools
from planner import candidates
from tests import synthetic  # noqa: F401  (registers PushRight-v0)
from tests.test_plan2explore import make_agent, member_forward, push_right_batch
from tests.test_planner import one_thread  # noqa: F401  (autouse: one thread for tiny tensors)
from tests.test_training import PUSH_RIGHT, read_metrics


def config(*extra, blocks=("tiny",)):
    """A tiny PushRight agent with the planner on (PUSH_RIGHT turns it off; this turns it back on)."""
    return tools.load_config(list(blocks), [*PUSH_RIGHT, "--logdir", "unused", "--use_plan", "True", *extra])


def plan_once(agent, seed=0):
    """One planning call from the first observation -> the rollout's result and the posterior."""
    post, prior, embed = agent.observe({"position": np.zeros(1, np.float32)}, None, is_first=True)
    torch.manual_seed(seed)
    agent.plan(agent.planner, post, prior, embed, 0, 50)
    agent.planner.record(0.0, False)
    return agent.planner.rollout._result(), post


def start_feats(agent, result, post):
    """feat(s_h) for h = 0..H-1: the state each action of the rollout is taken from ``[H, N, F]``."""
    start = agent.world_model.rssm.get_feat(post).expand(result.feats.shape[1], -1)
    return torch.cat([start[None], result.feats[:-1]], 0)


# --------------------------------------------------------------------------- the score


def test_plan_scores_with_a_novelty_term_by_hand():
    rewards = torch.tensor([[1.0, 0.0], [2.0, 1.0]])  # [H=2, N=2]
    entropies = torch.tensor([[0.5, 3.0], [0.5, 3.0]])
    novelties = torch.tensor([[4.0, -1.0], [2.0, 0.0]])
    # 1*(1+2) + 1*(0.5+0.5) + 0.5*(4+2) = 7;  1*(0+1) + 1*(3+3) + 0.5*(-1+0) = 6.5
    assert torch.allclose(
        candidates.plan_scores(rewards, entropies, 1.0, 1.0, novelties, 0.5), torch.tensor([7.0, 6.5])
    )
    # 2*3 + 0*1 + 1*6 = 12;  2*1 + 0*6 + 1*(-1) = 1
    assert torch.allclose(
        candidates.plan_scores(rewards, entropies, 2.0, 0.0, novelties, 1.0), torch.tensor([12.0, 1.0])
    )
    # weight 0 or no novelties: the paper's two-term score
    two_terms = torch.tensor([4.0, 7.0])
    assert torch.allclose(candidates.plan_scores(rewards, entropies, 1.0, 1.0, novelties, 0.0), two_terms)
    assert torch.allclose(candidates.plan_scores(rewards, entropies, 1.0, 1.0), two_terms)


def test_rollout_needs_a_novelty_fn_when_the_weight_is_on():
    agent = make_agent(config("--plan_novelty_weight", "1.0"))
    wm = agent.world_model
    with torch.no_grad():
        start = wm.rssm.initial(1)
    rollout = candidates.CandidateRollout(4, 2, novelty_weight=1.0, cuda_graph=False)
    with pytest.raises(ValueError, match="novelty_fn"):
        rollout(wm.rssm, wm.heads["reward"], agent.behavior.actor, start)


def action_disagreement_agent(*extra):
    """A tiny agent whose ensemble (no hidden layer, action-conditioned) has member m predict
    m * a[0] in every target dimension: its disagreement is |a[0]| * std(0, ..., M-1)."""
    agent = make_agent(
        config(
            "--disag_action_cond", "True", "--disag_layers", "0", "--disag_log", "False", "--disag_models", "4", *extra
        )
    )
    ensemble = agent.disagreement_model().ensemble
    feat_dim = agent.world_model.rssm.feat_dim
    with torch.no_grad():
        ensemble.out_weight.zero_()
        ensemble.out_bias.zero_()
        for m in range(4):
            ensemble.out_weight[m, feat_dim + 0, :] = float(m)
    return agent, float(torch.arange(4.0).std())


def test_a_candidate_with_more_disagreement_scores_higher():
    agent, spread = action_disagreement_agent(
        "--plan_novelty_weight",
        "2.0",
        "--plan_reward_weight",
        "0.0",
        "--plan_entropy_weight",
        "0.0",
        "--plan_choices",
        "32",
    )
    result, _ = plan_once(agent)
    actions = result.actions[..., 0]  # [H, N]
    assert torch.allclose(result.novelties, actions.abs() * spread, atol=1e-5)
    novelty = result.novelties.sum(0)  # [N]
    assert torch.allclose(result.scores, 2.0 * novelty, atol=1e-5)
    assert int(result.best) == int(novelty.argmax())
    assert float(novelty.min()) < float(novelty.max())  # the choice was not trivial
    order = novelty.argsort()
    assert (result.scores[order].diff() >= 0).all()  # more disagreement, higher score
    summary = result.summary_dict()
    assert summary["chosen_novelty"] == pytest.approx(float(result.novelties[:, int(result.best)].mean()), rel=1e-5)
    assert summary["candidate_novelty"] == pytest.approx(float(result.novelties.mean()), rel=1e-5)
    assert summary["chosen_novelty"] > summary["candidate_novelty"]
    # Beside a reward and an entropy: the novelty term is exactly the weight times the disagreement.
    agent, spread = action_disagreement_agent("--plan_novelty_weight", "0.5", "--plan_choices", "32")
    result, _ = plan_once(agent)
    rest = (result.rewards + result.entropies).sum(0)
    assert torch.allclose(result.scores - rest, 0.5 * result.novelties.sum(0), atol=1e-4)
    assert torch.allclose(result.novelties, result.actions[..., 0].abs() * spread, atol=1e-5)


# --------------------------------------------------------------------------- the callable


def independent_disagreement(agent, feats, actions):
    """Plan2Explore's disagreement from the members run one by one (tests/test_plan2explore.py)."""
    ensemble = agent.disagreement_model().ensemble
    inputs = torch.cat([feats, actions], -1) if agent.disagreement_model().action_cond else feats
    preds = torch.stack([member_forward(ensemble, m, inputs, True) for m in range(ensemble.models)])
    return torch.log(preds.std(0).mean(-1))


@pytest.mark.parametrize("action_cond", [False, True])
@pytest.mark.parametrize(
    "blocks, term", [(("tiny", "score_disagreement"), "entropies"), (("tiny", "plan_p2e"), "novelties")]
)
def test_the_disagreement_callable_equals_the_ensembles_disagreement(action_cond, blocks, term):
    agent = make_agent(config("--disag_action_cond", str(action_cond), blocks=blocks))
    with torch.no_grad():  # a trained-looking ensemble: members that differ more than at init
        for p in agent.disagreement_model().ensemble.parameters():
            p.add_(0.1 * torch.randn_like(p))
    result, post = plan_once(agent)
    with torch.no_grad():
        expected = independent_disagreement(agent, start_feats(agent, result, post), result.actions)
    assert torch.allclose(getattr(result, term), expected, atol=1e-4)
    if term == "entropies":  # disagreement instead of the prior entropy
        assert torch.allclose(result.novelties, torch.zeros_like(result.novelties))
    else:  # beside the prior entropy
        assert (result.entropies > 0).all()
    if not action_cond:  # the first step's input is the real state: shared
        assert torch.allclose(expected[0], expected[0, :1].expand_as(expected[0]))


def test_plan_p2e_candidates_come_from_the_exploration_actor_while_it_explores():
    agent = make_agent(config(blocks=("tiny", "plan_p2e")))
    assert isinstance(agent.explorer, exploration.Plan2Explore) and agent.planner is not None
    calls = {"expl": 0, "task": 0}
    agent.explorer.behavior.actor.register_forward_hook(lambda *_: calls.__setitem__("expl", calls["expl"] + 1))
    agent.behavior.actor.register_forward_hook(lambda *_: calls.__setitem__("task", calls["task"] + 1))
    post, prior, embed = agent.observe({"position": np.zeros(1, np.float32)}, None, is_first=True)
    agent.plan(agent.planner, post, prior, embed, 0, 50, explore=True)
    agent.planner.record(0.0, False)
    assert calls["expl"] > 0 and calls["task"] == 0
    calls.update(expl=0)
    agent.plan(agent.planner, post, prior, embed, 0, 50, explore=False)  # after expl_until; evaluation
    agent.planner.record(0.0, False)
    assert calls["task"] > 0 and calls["expl"] == 0


# --------------------------------------------------------------------------- which ensemble, trained, checkpointed


def test_the_ensemble_exists_only_when_the_planner_reads_it():
    assert make_agent(config()).disagreement_model() is None
    assert make_agent(config("--plan_novelty_weight", "1.0", "--use_plan", "False")).novelty is None
    plain = make_agent(config())
    assert not any(k.startswith("novelty.") for k in plain.state_dict())
    assert set(plain.optimizer_state()) == {"model", "actor", "critic"}
    for blocks in (("tiny", "score_disagreement"), ("tiny", "score_entropy_disagreement")):
        agent = make_agent(config(blocks=blocks))
        assert isinstance(agent.novelty, exploration.NoveltyEnsemble) and agent.disagreement_model() is agent.novelty
        assert any(k.startswith("novelty.ensemble.") for k in agent.state_dict())
        assert "novelty_ensemble" in agent.optimizer_state()
    p2e = make_agent(config(blocks=("tiny", "plan_p2e")))
    assert p2e.novelty is None and p2e.disagreement_model() is p2e.explorer  # Plan2Explore's own ensemble
    assert "novelty_ensemble" not in p2e.optimizer_state()


def test_the_planners_own_ensemble_trains_and_round_trips_through_the_checkpoint(tmp_path):
    cfg = config("--disag_action_cond", "True", blocks=("tiny", "score_entropy_disagreement"))
    batch = push_right_batch(first_at=(0, 9))
    agent = make_agent(cfg, seed=0)
    before = {k: v.clone() for k, v in agent.novelty.state_dict().items()}
    for _ in range(3):
        metrics = agent.update(batch)
    assert torch.isfinite(metrics["novelty_ensemble_loss"]) and "novelty_ensemble_grad_norm" in metrics
    assert not any(k.startswith("expl_") for k in metrics)
    assert not all(torch.equal(before[k], v) for k, v in agent.novelty.state_dict().items())
    dreamer.write_checkpoint(tmp_path / "ckpt.pt", agent, {"step": 7}, np.random.default_rng(1))
    restored = make_agent(cfg, seed=123)
    dreamer.load_checkpoint(tmp_path / "ckpt.pt", restored, {}, np.random.default_rng(5))
    for key, value in agent.novelty.state_dict().items():
        assert torch.equal(value, restored.novelty.state_dict()[key]), key
    steps = {float(s["step"]) for s in restored.optimizer_state()["novelty_ensemble"]["state"].values()}
    assert steps == {3.0}
    torch.manual_seed(9)
    expected = agent.update(batch)
    torch.manual_seed(9)
    actual = restored.update(batch)
    assert torch.equal(expected["novelty_ensemble_loss"], actual["novelty_ensemble_loss"])
    # A checkpoint without the ensemble does not load into a config that has one.
    plain = make_agent(config())
    dreamer.write_checkpoint(tmp_path / "plain.pt", plain, {"step": 1}, np.random.default_rng(0))
    with pytest.raises(tools.ConfigError, match="cannot resume"):
        dreamer.load_checkpoint(tmp_path / "plain.pt", make_agent(cfg), {}, np.random.default_rng(0))


def test_novelty_metrics_are_logged_only_with_a_novelty_term():
    off = make_agent(config())
    plan_once(off)
    assert "plan_chosen_entropy" in off.planner.log_metrics()
    plan_once(off)
    logs = off.planner.log_metrics()
    assert "plan_chosen_entropy" in logs and not any(
        "novelty" in k for k in logs
    )  # a second call's logs, without novelty
    on = make_agent(config(blocks=("tiny", "score_entropy_disagreement")))
    plan_once(on)
    logs = on.planner.log_metrics()
    for key in (
        "plan_chosen_novelty",
        "plan_candidate_novelty",
        "plan_candidate_novelty_std",
        "plan_chosen_mode_rank",
        "plan_candidate_entropy_std",
    ):
        assert key in logs and math.isfinite(logs[key]), key


def test_config_errors_name_the_key():
    with pytest.raises(tools.ConfigError, match="'plan_entropy_source'.*disagreement"):
        config("--plan_entropy_source", "ensemble")
    with pytest.raises(tools.ConfigError, match="'plan_novelty_weight'.*>= 0"):
        config("--plan_novelty_weight", "-1.0")
    with pytest.raises(tools.ConfigError, match="'plan_novelty_weight'.*float"):
        config("--plan_novelty_weight", "lots")
    with pytest.raises(tools.ConfigError, match="plan_novelty_weight.*twice"):
        make_agent(config("--plan_novelty_weight", "1.0", blocks=("tiny", "score_disagreement")))
    # plan2explore with the planner is plan_p2e now, not an error
    assert make_agent(config(blocks=("tiny", "plan2explore"), *("--use_plan", "True"))).planner is not None


def test_plan_p2e_block():
    cfg = tools.load_config(["maze", "plan_p2e"])
    assert cfg.expl_behavior == "plan2explore" and cfg.use_plan and cfg.plan_novelty_weight > 0
    assert cfg.plan_entropy_source == "prior"


# --------------------------------------------------------------------------- end to end


@pytest.mark.slow
def test_maze_plan_p2e_trains_logs_and_resumes(tmp_path, capsys):
    argv = ["--configs", "maze", "plan_p2e", "tiny", "--logdir", str(tmp_path), "--log_every", "100", "--device", "cpu"]
    assert dreamer.main([*argv, "--steps", "300"]) == 0
    first = read_metrics(tmp_path)
    logged = [m for m in first if "plan_chosen_novelty" in m]
    assert logged, first
    assert all(math.isfinite(m["plan_chosen_novelty"]) and math.isfinite(m["plan_candidate_novelty"]) for m in logged)
    assert any("expl_ensemble_loss" in m and "expl_intr_reward_mean" in m for m in first)
    assert any("plan_replans" in m for m in first)  # the planner acts
    checkpoint = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    updates_before = checkpoint["counters"]["updates"]
    assert checkpoint["counters"]["step"] == 300 and updates_before > 0
    ensemble_before = checkpoint["agent"]["explorer.ensemble.out_weight"]
    capsys.readouterr()
    assert dreamer.main([*argv, "--steps", "400"]) == 0
    assert "Resuming" in capsys.readouterr().err
    checkpoint = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    counters = checkpoint["counters"]
    assert counters["step"] == 400 and counters["updates"] > updates_before
    # The ensemble's optimiser took one step per update across the resume: weights and state were restored.
    steps = {float(s["step"]) for s in checkpoint["optimizers"]["expl_ensemble"]["state"].values()}
    assert steps == {float(counters["updates"])}
    assert not torch.equal(checkpoint["agent"]["explorer.ensemble.out_weight"], ensemble_before)
    metrics = read_metrics(tmp_path)
    assert metrics[: len(first)] == first
    assert any("plan_chosen_novelty" in m and m["step"] > 300 for m in metrics)


@pytest.mark.slow
def test_score_entropy_disagreement_trains_its_own_ensemble_and_resumes(tmp_path):
    cfg = lambda steps: tools.load_config(
        ["tiny", "score_entropy_disagreement"],
        [
            *PUSH_RIGHT,
            "--use_plan",
            "True",
            "--logdir",
            str(tmp_path),
            "--steps",
            str(steps),
            "--prefill",
            "100",
            "--log_every",
            "40",
        ],
    )
    dreamer.train(cfg(160))
    first = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    dreamer.train(cfg(200))
    second = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    steps = {float(s["step"]) for s in second["optimizers"]["novelty_ensemble"]["state"].values()}
    assert (
        steps == {float(second["counters"]["updates"])} and second["counters"]["updates"] > first["counters"]["updates"]
    )
    metrics = read_metrics(tmp_path)
    assert any("novelty_ensemble_loss" in m for m in metrics)
    assert any("plan_chosen_novelty" in m for m in metrics)
