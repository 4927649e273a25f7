"""The planner (planner/): candidate imagination and selection on a real tiny RSSM, the p^2
squash and the replan draw, the plan state machine, the meta reward, the meta-head's initial
bias, PPO training and the state_dict round trip."""

import io
import math

import numpy as np
import pytest
import torch

import distributions as D
import networks
import planner
import tools
from planner import candidates, meta

A, E = 2, 5  # action and embedding sizes of the tiny model


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny tensors: one thread is faster and immune to a busy second core."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def tiny_model(seed=0, discrete=4, norm=True):
    torch.manual_seed(seed)
    rssm = networks.RSSM(
        stoch=3, deter=6, hidden=8, discrete=discrete, action_dim=A, embed_dim=E, rec_depth=1, norm=norm, unimix=0.01
    )
    reward = networks.TwoHotHead(rssm.feat_dim, 1, 8, "SiLU", True, 1.0)
    actor = networks.ActorHead(rssm.feat_dim, A, 1, 8, "SiLU", True, "normal", 0.1, 1.0, 0.01, 1.0)
    return rssm, reward, actor


def observe(rssm, state, prev_action, embed, is_first):
    with torch.no_grad():
        return rssm.obs_step(state, prev_action, embed, torch.tensor([float(is_first)]))


def planner_config(**overrides):
    """The planner's keys from configs.yaml (the one source of their values), with ``overrides``."""
    defaults = tools.load_config()
    return {**{key: defaults[key] for key in planner.PLANNER_KEYS}, **overrides}


SMALL = planner_config(
    plan_max_horizon=4,
    plan_choices=16,
    buffer_size=128,
    buffer_minimum=8,
    plan_train_every=4,
    plan_update_size=32,
    num_epochs=2,
    sub_batch_size=8,
    num_cells=16,
    seq_length=2,
)


class Driver:
    """Runs a planner against random embeddings the way dreamer.py would."""

    def __init__(self, planner_, model, episode_length=10, seed=1):
        self.planner, (self.rssm, self.reward, self.actor) = planner_, model
        self.episode_length = episode_length
        self.gen = torch.Generator().manual_seed(seed)
        self.state, self.prev, self.t = self.rssm.initial(1), torch.zeros(1, A), 0
        self.state = {k: v.detach() for k, v in self.state.items()}

    def step(self, train_step=None):
        embed = torch.randn(1, E, generator=self.gen)
        post, prior = observe(self.rssm, self.state, self.prev, embed, self.t == 0)
        action = self.planner.act(
            self.rssm,
            self.reward,
            self.actor,
            post=post,
            prior=prior,
            embed=embed,
            step_in_episode=self.t,
            time_limit=self.episode_length,
            is_first=self.t == 0,
        )
        done = self.t == self.episode_length - 1
        self.planner.record(float(action.sum()), done)
        metrics = self.planner.maybe_train(train_step) if train_step is not None else {}
        self.state, self.prev = post, action
        self.t = 0 if done else self.t + 1
        return action, metrics


def count_rollouts(planner_):
    calls = []
    original = planner_.rollout

    def wrapped(*args):
        calls.append(1)
        return original(*args)

    planner_.rollout = wrapped
    return calls


def set_meta_bias(planner_, index):
    """Make the meta-head choose p = index / (Q - 1) with probability ~1."""
    with torch.no_grad():
        bias = planner_.head.actor.net[-1].bias
        bias.fill_(-50.0)
        bias[index] = 50.0


# --------------------------------------------------------------------------- candidates


def sign_reward_model():
    """A tiny RSSM (no layer norm) whose deter[0] ~ sign(action[0]) after every step, and a
    reward head whose reward is +0.88 for deter[0] > 0 and -0.88 for deter[0] < 0."""
    rssm, reward, actor = tiny_model(norm=False)
    with torch.no_grad():
        linear = rssm.img_in[0]  # Linear(stoch_flat + A -> hidden), then SiLU
        linear.weight.zero_()
        linear.bias.zero_()
        linear.weight[0, rssm.stoch_flat] = 1.0  # x0 = SiLU(action[0]): same sign as the action
        gru = rssm.cell.linear  # -> [reset | candidate | update], deter 6 each
        deter = rssm.deter
        gru.weight.zero_()
        gru.bias.zero_()
        gru.bias[:deter] = 20.0  # reset gate ~1
        gru.weight[deter + 0, 0] = 500.0  # candidate[0] = tanh(500 x0) ~ sign(action[0])
        gru.bias[2 * deter :] = 30.0  # update gate ~1: deter = candidate
    head = networks.TwoHotHead(rssm.feat_dim, 0, 8, "SiLU", True, 1.0)  # feat -> Linear -> 255 bins
    with torch.no_grad():
        head.mlp.out.weight.zero_()
        head.mlp.out.bias.zero_()
        up, down = 131, 123  # bins +-0.63 in symlog space: reward +-0.878
        head.mlp.out.weight[up, rssm.stoch_flat + 0] = 50.0
        head.mlp.out.weight[down, rssm.stoch_flat + 0] = -50.0
    return rssm, head, actor


def test_selection_picks_the_argmax_of_a_known_reward():
    rssm, head, actor = sign_reward_model()
    with torch.no_grad():
        start = rssm.initial(1)
    rollout = candidates.CandidateRollout(num_candidates=64, horizon=3, reward_weight=1.0, entropy_weight=0.0)
    torch.manual_seed(3)
    result = rollout(rssm, head, actor, start)
    positives = (result.actions[..., 0] > 0).sum(0)  # [N]: steps with a positive action
    # The reward follows the action's sign, so the best plan has the most positive actions.
    expected = torch.sign(result.actions[..., 0]) * (math.exp(0.63) - 1.0)  # symexp(+-0.63) = +-0.878
    clear = result.actions[..., 0].abs() > 1e-3  # |a| ~ 0 is not saturated
    assert torch.allclose(result.rewards[clear], expected[clear], atol=0.01)
    best = int(result.best)
    assert int(positives[best]) == int(positives.max())
    assert int(positives.min()) < int(positives.max())  # the choice was not trivial
    assert best == int(torch.argmax(candidates.plan_scores(result.rewards, result.entropies, 1.0, 0.0)))
    assert torch.equal(result.plan_actions, result.actions[:, best])
    assert torch.equal(result.final_feat, result.feats[-1, best])


@pytest.mark.parametrize("weights", [(1.0, 1.0), (1.0, 0.0), (0.0, 1.0), (2.0, 0.5)])
def test_selection_is_the_argmax_of_the_weighted_score(weights):
    rssm, reward, actor = tiny_model()
    with torch.no_grad():
        start = rssm.initial(1)
    rollout = candidates.CandidateRollout(32, 5, *weights)
    result = rollout(rssm, reward, actor, start)
    score = (weights[0] * result.rewards + weights[1] * result.entropies).sum(0)
    assert torch.allclose(result.scores, score, atol=1e-5)
    assert int(result.best) == int(score.argmax())
    summary = result.summary_dict()
    assert math.isclose(summary["chosen_score"], float(score.max()), rel_tol=1e-5, abs_tol=1e-5)
    assert math.isclose(summary["candidate_score"], float(score.mean()), rel_tol=1e-5, abs_tol=1e-5)


def test_summary_spreads_and_mode_rank_are_recomputed_from_the_candidates():
    rssm, head, actor = sign_reward_model()
    with torch.no_grad():
        start = rssm.initial(1)
        mode = actor(rssm.get_feat(start)).mode()[0]  # [A]
    rollout = candidates.CandidateRollout(num_candidates=64, horizon=3, reward_weight=1.0, entropy_weight=0.0)
    torch.manual_seed(3)
    result = rollout(rssm, head, actor, start)
    summary = result.summary_dict()
    scores = result.scores
    assert math.isclose(
        summary["candidate_score_std"], float(((scores - scores.mean()) ** 2).mean().sqrt()), rel_tol=1e-4, abs_tol=1e-5
    )
    assert summary["candidate_score_std"] > 0.1  # the candidates do differ here
    per_candidate_reward = result.rewards.mean(0)
    assert math.isclose(
        summary["candidate_reward_std"], float(per_candidate_reward.std(correction=0)), rel_tol=1e-4, abs_tol=1e-5
    )
    distance = [float((result.actions[0, n] - mode).norm()) for n in range(64)]
    best = int(result.best)
    assert math.isclose(summary["candidate_mode_distance"], sum(distance) / 64, rel_tol=1e-4)
    closer = sum(d < distance[best] for d in distance) / 64
    assert math.isclose(summary["chosen_mode_rank"], closer, abs_tol=1e-6)


def test_plan_scores_pure_function():
    rewards = torch.tensor([[1.0, 0.0], [2.0, 1.0]])
    entropies = torch.tensor([[0.5, 3.0], [0.5, 3.0]])
    assert torch.allclose(candidates.plan_scores(rewards, entropies, 1.0, 1.0), torch.tensor([4.0, 7.0]))
    assert torch.allclose(candidates.plan_scores(rewards, entropies, 1.0, 0.0), torch.tensor([3.0, 1.0]))
    assert int(candidates.select_plan(torch.tensor([1.0, 3.0, 3.0]))) == 1


def test_continue_weights_and_weighted_scores_by_hand():
    continues = torch.tensor([[0.5, 1.0], [0.2, 1.0], [0.9, 0.0]])  # c(s_1), c(s_2), c(s_3) of 2 candidates
    weights = candidates.continue_weights(continues)
    # w_0 = 1 (the step from the real state); w_1 = c(s_1); w_2 = c(s_1) c(s_2); c(s_3) weights nothing
    assert torch.allclose(weights, torch.tensor([[1.0, 1.0], [0.5, 1.0], [0.1, 1.0]]))
    rewards = torch.tensor([[1.0, 0.0], [2.0, 1.0], [0.0, 0.0]])
    entropies = torch.tensor([[0.5, 3.0], [0.5, 3.0], [10.0, 10.0]])
    # candidate 0: 1.5 + 0.5 * 2.5 + 0.1 * 10 = 3.75; candidate 1: 3 + 4 + 10 = 17
    scores = candidates.plan_scores(rewards, entropies, 1.0, 1.0, step_weights=weights)
    assert torch.allclose(scores, torch.tensor([3.75, 17.0]))


class _ConstantContinue(torch.nn.Module):
    """A continue head that says the episode ends after the first imagined step (c = 0 everywhere)."""

    def forward(self, feat):
        return D.Bernoulli(torch.full((*feat.shape[:-1], 1), -30.0))


def test_continue_weighted_rollout_scores_only_the_steps_the_episode_lasts():
    rssm, reward, actor = tiny_model()
    with torch.no_grad():
        start = rssm.initial(1)
    rollout = candidates.CandidateRollout(32, 5, 1.0, 1.0, continue_weight=True)
    with pytest.raises(ValueError, match="plan_continue_weight.*continue head"):
        rollout(rssm, reward, actor, start)
    result = rollout(rssm, reward, actor, start, continue_head=_ConstantContinue())
    # c ~ 0: only the step from the real state counts, so the choice is the best first step
    assert torch.allclose(result.step_weights[0], torch.ones(32)) and float(result.step_weights[1:].max()) < 1e-12
    first = result.rewards[0] + result.entropies[0]
    assert torch.allclose(result.scores, first, atol=1e-5) and int(result.best) == int(first.argmax())
    plain = candidates.CandidateRollout(32, 5, 1.0, 1.0)(rssm, reward, actor, start, continue_head=_ConstantContinue())
    assert torch.equal(plain.step_weights, torch.ones(5, 32))  # off: the paper's plain sum, the head unused
    assert torch.allclose(plain.scores, (plain.rewards + plain.entropies).sum(0), atol=1e-5)


@pytest.mark.parametrize("discrete", [4, 0])
def test_candidate_entropies_equal_the_prior_entropy_recomputed_independently(discrete):
    rssm, reward, actor = tiny_model(discrete=discrete)
    with torch.no_grad():
        start = rssm.initial(1)
    H, N = 4, 8
    result = candidates.CandidateRollout(N, H)(rssm, reward, actor, start)
    stoch_size = rssm.stoch_flat
    with torch.no_grad():
        state = {k: v.expand(N, *v.shape[1:]) for k, v in start.items()}
        for h in range(H):
            prior = rssm.img_step(state, result.actions[h].clone())  # deterministic given state and action
            if discrete:
                probs = D.unimix_probs(prior["logits"], 0.01)
                expected = -(probs * probs.log()).sum((-2, -1))
            else:
                expected = (0.5 + 0.5 * math.log(2 * math.pi) + prior["std"].log()).sum(-1)
            assert torch.allclose(result.entropies[h], expected, atol=1e-4)
            feat = result.feats[h]
            assert torch.allclose(feat[:, stoch_size:], prior["deter"], atol=1e-5)
            assert torch.allclose(result.rewards[h], reward(feat).mode().squeeze(-1), atol=1e-5)
            stoch = feat[:, :stoch_size]
            state = {
                "deter": feat[:, stoch_size:],
                "stoch": stoch.reshape(N, rssm.stoch, discrete) if discrete else stoch,
            }


def test_fp32_rescoring_reproduces_an_fp32_rollout_exactly():
    """rescore_fp32 replays a rollout's own actions and latents: on an fp32 rollout it must find
    the same scores, so any difference it reports for bf16 is the precision's."""
    rssm, reward, actor = tiny_model()
    with torch.no_grad():
        start = rssm.initial(1)
    result = candidates.CandidateRollout(32, 5, reward_weight=0.7, entropy_weight=1.3)(rssm, reward, actor, start)
    check = candidates.rescore_fp32(rssm, reward, start, result, reward_weight=0.7, entropy_weight=1.3)
    assert torch.allclose(check["scores"], result.scores, atol=1e-5)
    assert float(check["agree"]) == 1.0 and float(check["regret"]) == 0.0


def test_bfloat16_rollout_agrees_with_fp32_on_the_same_trajectories():
    """plan_precision 16: the bf16 call's scores differ from fp32 ones (it really ran in bf16) by
    a small fraction of the spread between candidates, and it picks the fp32 best in nearly every
    call. Tolerances: score error <= 10% of the candidates' score std, agreement >= 18 of 20."""
    torch.manual_seed(3)
    rssm = networks.RSSM(stoch=8, deter=64, hidden=64, discrete=8, action_dim=A, embed_dim=E, rec_depth=1)
    reward = networks.TwoHotHead(rssm.feat_dim, 2, 64, "SiLU", True, 1.0)
    actor = networks.ActorHead(rssm.feat_dim, A, 2, 64, "SiLU", True, "normal", 0.1, 1.0, 0.01, 1.0)
    rollout = candidates.CandidateRollout(64, 8, precision=16)
    agree, errors = [], []
    for seed in range(20):
        with torch.no_grad():
            start, _ = rssm.obs_step(rssm.initial(1), torch.zeros(1, A), torch.randn(1, E), torch.ones(1))
        result = rollout(rssm, reward, actor, start)
        assert result.scores.dtype == torch.float32 and result.feats.dtype == torch.float32
        check = candidates.rescore_fp32(rssm, reward, start, result)
        spread = float(check["scores"].std())
        errors.append(float(check["score_error"].abs().max()) / spread)
        agree.append(float(check["agree"]))
    assert max(errors) > 0.0  # not fp32 in disguise
    assert max(errors) <= 0.10, errors
    assert sum(agree) >= 18, agree
    with pytest.raises(ValueError, match="plan_precision"):
        candidates.CandidateRollout(8, 4, precision=8)


def test_one_rollout_switches_between_fp32_and_bf16():
    """plan_precision auto times one rollout at 32 then 16 (then keeps one): its fp32 buffers are
    inference tensors, which a bf16 call (under no_grad) must not write in place. Each switch
    must give that precision's own result: fp32 again equals the first fp32 call exactly."""
    rssm, reward, actor = tiny_model()
    with torch.no_grad():
        start = rssm.initial(1)
    rollout = candidates.CandidateRollout(16, 4)
    results = {}
    for precision in (32, 16, 32):
        rollout.precision = precision
        torch.manual_seed(0)
        result = rollout(rssm, reward, actor, start)
        results.setdefault(precision, []).append(result.scores.clone())
    assert torch.equal(results[32][0], results[32][1])
    assert not torch.equal(results[16][0], results[32][0])  # the bf16 call really ran in bf16
    assert torch.allclose(results[16][0], results[32][0], atol=0.1 * float(results[32][0].std()) + 1e-3)


def test_rollout_reuses_its_buffers_and_draws_nothing_to_allocate():
    rssm, reward, actor = tiny_model()
    with torch.no_grad():
        start = rssm.initial(1)
    rollout = candidates.CandidateRollout(8, 3)
    torch.manual_seed(5)
    first = rollout(rssm, reward, actor, start)
    pointer = first.actions.data_ptr()
    first_actions = first.actions.clone()
    torch.manual_seed(5)
    second = rollout(rssm, reward, actor, start)
    assert second.actions.data_ptr() == pointer
    assert torch.equal(second.actions, first_actions)  # allocation probe did not consume RNG
    fresh = candidates.CandidateRollout(8, 3)
    torch.manual_seed(5)
    assert torch.equal(fresh(rssm, reward, actor, start).actions, first_actions)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_graph_matches_its_own_scores_and_falls_back(monkeypatch):
    rssm, reward, actor = (m.cuda() for m in tiny_model())
    with torch.no_grad():
        start = rssm.initial(1)
    rollout = candidates.CandidateRollout(32, 4)
    result = rollout(rssm, reward, actor, start)
    assert rollout.graphed
    scores = candidates.plan_scores(result.rewards, result.entropies)
    assert torch.allclose(result.scores, scores, atol=1e-4)
    assert int(result.best) == int(scores.argmax())
    again = rollout(rssm, reward, actor, start)
    assert again.actions.data_ptr() == result.actions.data_ptr()

    def broken(*args, **kwargs):
        raise RuntimeError("no graphs today")

    monkeypatch.setattr(torch.cuda, "graph", broken)
    fallback = candidates.CandidateRollout(32, 4)
    with pytest.warns(UserWarning, match="CUDA graph capture failed"):
        out = fallback(rssm, reward, actor, start)
    assert not fallback.graphed and fallback.graph_failed
    assert int(out.best) == int(candidates.plan_scores(out.rewards, out.entropies).argmax())


# --------------------------------------------------------------------------- meta-head pieces


def test_p_squared_squash_and_replan_draw():
    probs = [meta.replan_probability(i, 5) for i in range(5)]
    assert probs == pytest.approx([0.0, 0.0625, 0.25, 0.5625, 1.0])
    assert meta.replan_draw(0.25, 0.2) and not meta.replan_draw(0.25, 0.3)
    assert not meta.replan_draw(meta.replan_probability(0, 5), 0.0)  # p = 0 never replans
    assert meta.replan_draw(meta.replan_probability(4, 5), 0.9999)  # p = 1 always does
    assert meta.replan_draw(meta.replan_probability(2, 5), 0.2499) and not meta.replan_draw(0.25, 0.25)
    assert torch.allclose(meta.meta_values(5), torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0]))
    tensor_probs = meta.replan_probability(torch.arange(5), 5)
    assert torch.allclose(tensor_probs, torch.tensor([0.0, 0.0625, 0.25, 0.5625, 1.0]))


@pytest.mark.parametrize("obs_dim", [40, 11273])
def test_initial_meta_policy_favours_intermediate_values(obs_dim):
    torch.manual_seed(0)
    head = meta.MetaHead(obs_dim, quant=5, num_cells=256, lr=3e-3)
    obs = torch.randn(64, obs_dim)
    with torch.no_grad():
        probs = head.actor(obs).probs
    middle, ends = probs[:, 1:4], probs[:, [0, 4]]
    assert (middle.min(1).values > ends.max(1).values).all()  # for every observation
    assert float(middle.sum(1).mean()) > 0.75
    linear = head.actor.net[0]
    assert math.isclose(float(linear.weight.detach().std()), math.sqrt(2.0 / obs_dim), rel_tol=0.05)  # He init


def test_meta_reward_on_a_hand_computed_sequence_with_an_episode_end():
    reward = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    entropy = np.array([10.0, 20.0, 30.0, 40.0, 50.0, 60.0])
    done = np.array([0, 0, 1, 0, 0, 0])
    # L = 2, factor L/2 = 1, signal r + H = [11, 22, 33, 44, 55, 66]:
    #   t=0: 11+22+33 (t..t+2, the episode's last step included) = 66
    #   t=1: 22+33 (cut after the episode end at t=2) = 55
    #   t=2: 33 (the episode's last step alone) = 33
    #   t=3: 44+55+66 = 165
    #   t=4, t=5: t+2 not recorded yet -> not ready
    values, ready = meta.meta_rewards(reward, entropy, done, seq_length=2)
    assert ready.tolist() == [True, True, True, True, False, False]
    assert values[:4].tolist() == [66.0, 55.0, 33.0, 165.0]
    # multipliers: 2 r + 0.5 H = [7, 14, 21, 28, 35, 42]
    values, _ = meta.meta_rewards(reward, entropy, done, 2, rew_multiplier=2.0, ent_multiplier=0.5)
    assert values[:4].tolist() == [42.0, 35.0, 21.0, 105.0]
    # L = 4: factor 2 and a longer window: t=0..2 are cut at the episode end; t=3 needs t=7.
    values, ready = meta.meta_rewards(reward, entropy, done, seq_length=4)
    assert ready.tolist() == [True, True, True, False, False, False]
    assert values[:3].tolist() == [132.0, 110.0, 66.0]
    # the buffer computes the same numbers incrementally, as steps arrive
    buffer = meta.MetaBuffer(16, obs_dim=3, seq_length=2, rew_multiplier=1.0, ent_multiplier=1.0)
    for t in range(6):
        buffer.add(torch.zeros(3), 0, 0.0, False, False, entropy[t], reward[t], bool(done[t]))
        if t == 2:
            assert buffer.ready_until == 3  # the episode end completes t = 0, 1, 2 at once
    assert buffer.ready_until == 4 and buffer.num_ready == 4
    assert buffer.meta_reward[:4].tolist() == [66.0, 55.0, 33.0, 165.0]
    assert np.isnan(buffer.meta_reward[4:6]).all()
    buffer.end_episode()  # a restart without done cuts at the newest step
    assert buffer.ready_until == 6 and buffer.meta_reward[4:6].tolist() == [55.0 + 66.0, 66.0]


def test_meta_buffer_is_a_fifo():
    buffer = meta.MetaBuffer(5, obs_dim=2, seq_length=1, rew_multiplier=1.0, ent_multiplier=0.0)
    for t in range(8):
        buffer.add(torch.full((2,), float(t)), t % 5, 0.0, True, False, 0.0, float(t), False)
    assert len(buffer) == 5 and buffer.oldest == 3 and buffer.total == 8
    start, stop = buffer.newest_ready(0)
    rows = buffer.rows(start, stop)
    assert buffer.obs[torch.as_tensor(rows), 0].tolist() == [3.0, 4.0, 5.0, 6.0]  # 7 still waits for t+1
    assert buffer.meta_reward[rows].tolist() == [0.5 * (3 + 4), 0.5 * (4 + 5), 0.5 * (5 + 6), 0.5 * (6 + 7)]


# --------------------------------------------------------------------------- the plan state machine


def test_forced_replan_at_the_end_of_a_plan_and_on_episode_start():
    model = tiny_model()
    p = planner.Planner(SMALL, model[0].feat_dim, E, A)
    set_meta_bias(p, 0)  # p = 0: the meta-head never asks for a replan
    calls = count_rollouts(p)
    drive = Driver(p, model, episode_length=10)
    H = SMALL["plan_max_horizon"]
    drive.step()  # episode start: forced
    assert len(calls) == 1
    for _ in range(H - 1):
        drive.step()
    assert len(calls) == 1  # the plan runs to its end
    drive.step()  # used up: forced
    assert len(calls) == 2
    for _ in range(10 - H - 1):  # rest of the episode: plan 2 ends at step 8, forced again
        drive.step()
    assert len(calls) == 3
    metrics = p.episode_metrics()
    assert metrics["plan_replans"] == 3 and metrics["plan_forced_replans"] == 3
    assert metrics["plan_length_max"] == H and metrics["plan_replan_prob_max"] == 0.0
    assert metrics["plan_length_mean"] == pytest.approx((4 + 4 + 2) / 3)
    assert metrics["plan_length_std"] == pytest.approx(np.std([4, 4, 2]))  # population std, 0.943
    drive.step()  # the next episode's first step: forced
    assert len(calls) == 4
    assert p.episode_metrics() == {}  # consumed


def test_episode_start_forces_a_replan_mid_plan():
    model = tiny_model()
    p = planner.Planner(SMALL, model[0].feat_dim, E, A)
    set_meta_bias(p, 0)
    calls = count_rollouts(p)
    drive = Driver(p, model, episode_length=2)  # episodes shorter than the plan
    for _ in range(6):
        drive.step()
    assert len(calls) == 3


def test_meta_head_p_one_replans_every_step_and_mpc_mode_does_too():
    model = tiny_model()
    p = planner.Planner(SMALL, model[0].feat_dim, E, A)
    set_meta_bias(p, 4)
    calls = count_rollouts(p)
    drive = Driver(p, model)
    for _ in range(5):
        drive.step()
    assert len(calls) == 5
    mpc = planner.Planner(dict(SMALL, plan_mpc=True), model[0].feat_dim, E, A)
    assert mpc.head is None and mpc.buffer is None
    calls = count_rollouts(mpc)
    drive = Driver(mpc, model)
    for _ in range(5):
        drive.step(train_step=0)
    assert len(calls) == 5 and mpc.maybe_train(10**6) == {}


def test_plan_actions_are_executed_in_order():
    model = tiny_model()
    p = planner.Planner(SMALL, model[0].feat_dim, E, A)
    set_meta_bias(p, 0)
    drive = Driver(p, model, episode_length=20)
    first, _ = drive.step()
    plan = p.plan_actions.clone()
    executed = [first] + [drive.step()[0] for _ in range(SMALL["plan_max_horizon"] - 1)]
    assert torch.equal(torch.cat(executed), plan)
    nxt, _ = drive.step()  # a new plan
    assert torch.equal(nxt[0], p.plan_actions[0])


def test_act_and_record_must_alternate():
    model = tiny_model()
    p = planner.Planner(SMALL, model[0].feat_dim, E, A)
    with pytest.raises(RuntimeError, match="record"):
        p.record(0.0, False)
    drive = Driver(p, model)
    drive.step()
    rssm, reward, actor = model
    post, prior = observe(rssm, drive.state, drive.prev, torch.zeros(1, E), False)
    p.act(
        rssm,
        reward,
        actor,
        post=post,
        prior=prior,
        embed=torch.zeros(1, E),
        step_in_episode=1,
        time_limit=10,
        is_first=False,
    )
    with pytest.raises(RuntimeError, match="twice"):
        p.act(
            rssm,
            reward,
            actor,
            post=post,
            prior=prior,
            embed=torch.zeros(1, E),
            step_in_episode=1,
            time_limit=10,
            is_first=False,
        )


def test_meta_observation_layout():
    embed, feat, greedy, final = (
        torch.ones(1, 3),
        torch.full((1, 4), 2.0),
        torch.full((1, 2), -1.0),
        torch.full((1, 4), 5.0),
    )
    obs = meta.meta_observation(embed, feat, 0.25, greedy, 0.5, True, final)
    assert obs.shape == (1, meta.observation_dim(3, 4, 2))
    assert obs[0].tolist() == [1.0] * 3 + [2.0] * 4 + [0.25] + [-1.0] * 2 + [0.5, 1.0] + [5.0] * 4


def test_config_comes_from_configs_yaml_and_is_validated():
    defaults = tools.load_config()
    cfg = planner.resolve_config(defaults)  # a whole agent config: the planner takes its keys
    assert cfg == {key: defaults[key] for key in planner.PLANNER_KEYS}
    assert "num_meta_action_lwr" not in cfg
    # The planner holds no default values of its own: a partial config names what is missing.
    with pytest.raises(ValueError, match="lacks plan_choices.*configs.yaml"):
        planner.resolve_config({k: v for k, v in cfg.items() if k != "plan_choices"})
    assert planner.resolve_config(dict(cfg, plan_choices=64.0, lr=1, unrelated="x"))["plan_choices"] == 64
    with pytest.raises(ValueError, match="plan_choices"):
        planner.resolve_config(dict(cfg, plan_choices=0))
    with pytest.raises(ValueError, match="plan_mpc"):
        planner.resolve_config(dict(cfg, plan_mpc="yes"))
    with pytest.raises(ValueError, match="buffer_size"):
        planner.resolve_config(dict(cfg, buffer_size=100, buffer_minimum=512))
    with pytest.raises(ValueError, match="plan_novelty_weight"):
        planner.resolve_config(dict(cfg, plan_novelty_weight=-0.5))
    with pytest.raises(ValueError, match="plan_precision.*32"):
        planner.resolve_config(dict(cfg, plan_precision=8))
    assert planner.Planner(dict(cfg, plan_precision=16), 10, 5, A).rollout.precision == 16
    for key in ("meta_target_kl", "meta_max_grad_norm"):
        with pytest.raises(ValueError, match=f"'{key}' must be >= 0"):
            planner.resolve_config(dict(cfg, **{key: -0.1}))
    with pytest.raises(ValueError, match="meta_obs_norm"):
        planner.resolve_config(dict(cfg, meta_obs_norm="yes"))
    with pytest.raises(ValueError, match="'meta_advantage' must be one of gae, reward, got 'critic'"):
        planner.resolve_config(dict(cfg, meta_advantage="critic"))
    with pytest.raises(ValueError, match="'meta_advantage' got 1"):
        planner.resolve_config(dict(cfg, meta_advantage=1))
    with pytest.raises(ValueError, match="'meta_kl_overshoot' must be one of undo, backtrack, got 'halve'"):
        planner.resolve_config(dict(cfg, meta_kl_overshoot="halve"))
    with pytest.raises(ValueError, match="'meta_kl_states' must be >= 0"):
        planner.resolve_config(dict(cfg, meta_kl_states=-1))


def test_meta_paper_is_the_listing_alone_and_the_default_adds_the_remedies():
    """The block that reproduces the collapse turns every remedy off; the default has them on, and a
    planner built from it standardises its input and hands PPO the KL stop and the clip."""
    paper = planner.resolve_config(tools.load_config(["meta_paper"]))
    default = planner.resolve_config(tools.load_config())
    assert (paper["meta_obs_norm"], paper["meta_target_kl"], paper["meta_max_grad_norm"]) == (False, 0.0, 0.0)
    assert paper["lr"] == 0.003 and paper["lmbda"] == 0.95 and paper["num_epochs"] == 30
    assert paper["meta_advantage"] == "gae"  # every PPO's: GAE on the critic's values
    changed = lambda key: key.startswith("meta_") or key in ("lr", "lmbda")
    assert {k: v for k, v in paper.items() if not changed(k)} == {k: v for k, v in default.items() if not changed(k)}
    assert default["meta_target_kl"] > 0 and default["meta_max_grad_norm"] > 0
    assert (planner.Planner(default, 10, 5, A).head.obs_norm is not None) == default["meta_obs_norm"]
    assert planner.Planner(paper, 10, 5, A).head.obs_norm is None


# --------------------------------------------------------------------------- training and state


def test_meta_head_trains_on_schedule_and_logs(monkeypatch):
    model = tiny_model()
    p = planner.Planner(SMALL, model[0].feat_dim, E, A)
    scores = []  # every planning call's candidate scores [N]
    call = candidates.CandidateRollout.__call__
    monkeypatch.setattr(
        candidates.CandidateRollout,
        "__call__",
        lambda self, *a, **k: (result := call(self, *a, **k), scores.append(result.scores.clone()))[0],
    )
    drive = Driver(p, model, episode_length=10)
    updates_at = []
    for step in range(1, 41):
        _, metrics = drive.step(train_step=step)
        if metrics:
            updates_at.append(step)
            assert math.isfinite(metrics["meta_policy_loss"]) and math.isfinite(metrics["meta_value_loss"])
    # buffer_minimum 8 with seq_length 2: 8 ready at step 10 (episode end), then every 4 steps
    assert updates_at == [10, 14, 18, 22, 26, 30, 34, 38]
    logs = p.log_metrics()
    for key in (
        "plan_latency_median",
        "plan_ppo_seconds",
        "meta_policy_loss",
        "meta_value_loss",
        "meta_entropy",
        "plan_chosen_score",
        "plan_candidate_score",
        "plan_chosen_entropy",
        "plan_candidate_entropy",
    ):
        assert key in logs and math.isfinite(logs[key]), key
    # the logged scores are the means over the calls of each call's best and mean candidate score
    assert len(scores) == logs["plan_calls"] > 1
    assert logs["plan_chosen_score"] == pytest.approx(float(np.mean([float(s.max()) for s in scores])), rel=1e-5)
    assert logs["plan_candidate_score"] == pytest.approx(float(np.mean([float(s.mean()) for s in scores])), rel=1e-5)
    assert p.log_metrics().get("plan_calls") is None  # reset after reading


def test_state_dict_round_trip_gives_the_same_next_actions():
    model = tiny_model()
    p = planner.Planner(SMALL, model[0].feat_dim, E, A)
    drive = Driver(p, model, episode_length=7)
    for step in range(1, 46):
        drive.step(train_step=step)
    assert p.updates > 0 and p.plan_active
    buffer = io.BytesIO()
    torch.save(p.state_dict(), buffer)
    buffer.seek(0)
    torch.manual_seed(123)  # a differently initialised planner
    q = planner.Planner(SMALL, model[0].feat_dim, E, A)
    q.load_state_dict(torch.load(buffer, weights_only=False))
    assert q.buffer.total == p.buffer.total and q.plan_pos == p.plan_pos
    keep = max(SMALL["plan_update_size"], SMALL["plan_train_every"] + SMALL["seq_length"]) + SMALL["seq_length"] + 1
    assert keep == 35  # what later updates can read
    assert len(p.buffer) == 45 and len(q.buffer) == keep
    for name, value in p.head.state_dict().items():
        assert torch.equal(value, q.head.state_dict()[name]), name
    twin = Driver(q, model, episode_length=7)
    twin.state, twin.prev, twin.t = drive.state, drive.prev, drive.t
    twin.gen.set_state(drive.gen.get_state())
    for step in range(46, 70):
        torch.manual_seed(step)
        a, ma = drive.step(train_step=step)
        torch.manual_seed(step)
        b, mb = twin.step(train_step=step)
        assert torch.equal(a, b), step
        assert ma.keys() == mb.keys()
    assert p.updates == q.updates > 0
    for name, value in p.head.state_dict().items():  # same updates: same optimiser state too
        assert torch.equal(value, q.head.state_dict()[name]), name
    with pytest.raises(ValueError, match="checkpoint"):
        planner.Planner(SMALL, model[0].feat_dim, E + 1, A).load_state_dict(p.state_dict())


@pytest.mark.slow
def test_bench_script_runs_on_a_tiny_model(tmp_path, capsys):
    import importlib.util
    import json
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "bench_planner.py"
    spec = importlib.util.spec_from_file_location("bench_planner", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "bench.json"
    bench.main(["--configs", "dmc_vision", "tiny", "--quick", "--device", "cpu", "--repeats", "1", "--out", str(out)])
    result = json.loads(out.read_text())
    assert {(c["H"], c["N"]) for c in result["latency"]} == {(16, 256), (16, 32), (16, 2), (4, 256), (4, 32), (4, 2)}
    assert all(c["flops"] > 0 and c["ratio"] > 0 for c in result["latency"])
    assert result["ppo_update"][0]["L"] == 8
    check = result["precision_check"]  # bf16 against fp32 on the same trajectories
    assert check["calls"] == 20 and check["bf16_median_s"] > 0
    assert check["score_error_over_std_max"] > 0.0  # the bf16 call did run in bf16
    assert "| H \\ N |" in capsys.readouterr().out
    # --key value overrides after the blocks, and the maze's two image keys at its size.
    bench.main(
        [
            "--configs",
            "maze",
            "tiny",
            "--quick",
            "--no-ppo",
            "--device",
            "cpu",
            "--repeats",
            "1",
            "--dyn_deter",
            "24",
            "--out",
            str(out),
        ]
    )
    result = json.loads(out.read_text())
    assert result["overrides"] == ["--dyn_deter", "24"] and bench.OBS_SHAPES.keys() == {"image", "map"}
    assert bench.ACTION_DIM == 3 and "feat 40," in capsys.readouterr().out  # 4 x 4 stoch + 24 deter
    with pytest.raises(SystemExit, match="closest valid names"):
        bench.main(["--configs", "tiny", "--dyn_detr", "24", "--out", str(out)])


# --------------------------------------------------------------------------- forced replans and the meta critic


def stored(p, name):
    start, stop = p.buffer.oldest, p.buffer.total
    return getattr(p.buffer, name)[p.buffer.rows(start, stop)].tolist()


def test_implemented_is_the_meta_heads_signal_and_forced_replans_are_flagged():
    model = tiny_model()
    never = planner.Planner(SMALL, model[0].feat_dim, E, A)
    set_meta_bias(never, 0)  # p = 0: never signals; replans only when forced
    drive = Driver(never, model, episode_length=10)
    for _ in range(10):
        drive.step()
    assert stored(never, "implemented") == [0.0] * 10
    assert stored(never, "forced") == [1.0 if t in (0, 4, 8) else 0.0 for t in range(10)]  # H = 4
    always = planner.Planner(SMALL, model[0].feat_dim, E, A)
    set_meta_bias(always, 4)  # p = 1: signals every step, so a plan never runs out
    drive = Driver(always, model, episode_length=5)
    for _ in range(10):
        drive.step()
    assert stored(always, "implemented") == [1.0] * 10
    assert stored(always, "forced") == [1.0, 0, 0, 0, 0] * 2  # episode starts only


def test_ppo_policy_loss_leaves_masked_samples_out():
    """The actor after an update on a batch with masked-out samples equals the actor after an
    update on the masked-in samples alone (the critic still sees them all)."""
    torch.manual_seed(0)
    obs = torch.randn(6, 4)
    batch = {
        "obs": obs,
        "action": torch.tensor([0, 1, 2, 0, 1, 2]),
        "log_prob": torch.full((6,), math.log(1 / 3)),
        "advantage": torch.tensor([1.0, -1.0, 0.5, 100.0, -50.0, 30.0]),
        "return": torch.randn(6),
        "policy_mask": torch.tensor([1.0, 1.0, 1.0, 0.0, 0.0, 0.0]),
    }
    keep = slice(0, 3)
    subset = {k: v[keep] for k, v in batch.items() if k != "policy_mask"}
    results = []
    for data in (batch, subset):
        torch.manual_seed(1)
        actor = meta.CategoricalPolicy(4, 3, 8)
        critic = planner.ppo.ValueNet(4, 8)
        opts = (torch.optim.Adam(actor.parameters(), 1e-2), torch.optim.Adam(critic.parameters(), 1e-2))
        planner.ppo.ppo_update(
            actor, critic, opts, data, num_epochs=1, sub_batch_size=6, clip_epsilon=0.2, entropy_eps=0.1
        )
        results.append(torch.cat([p.detach().flatten() for p in actor.parameters()]))
    assert torch.allclose(results[0], results[1], atol=1e-6)
    torch.manual_seed(1)
    unmasked_actor = meta.CategoricalPolicy(4, 3, 8)
    planner.ppo.ppo_update(
        unmasked_actor,
        planner.ppo.ValueNet(4, 8),
        torch.optim.Adam(unmasked_actor.parameters(), 1e-2),
        {k: v for k, v in batch.items() if k != "policy_mask"},
        1,
        6,
        0.2,
        0.1,
    )
    assert not torch.allclose(torch.cat([p.detach().flatten() for p in unmasked_actor.parameters()]), results[0])


def test_masked_normalisation_uses_the_masked_in_entries():
    x, mask = torch.tensor([1.0, 3.0, 1000.0]), torch.tensor([1.0, 1.0, 0.0])
    out = planner.ppo.normalize(x, mask=mask)
    assert out[:2].tolist() == pytest.approx([-1.0, 1.0], abs=1e-6)
    assert planner.ppo.normalize(x, mask=torch.tensor([0.0, 1.0, 0.0])).tolist() == [0.0, 0.0, 0.0]
    assert planner.ppo.masked_mean(x, mask).item() == 2.0


def test_meta_update_trains_the_policy_on_decided_steps_only_and_logs_the_critic():
    model = tiny_model()
    p = planner.Planner(SMALL, model[0].feat_dim, E, A)
    set_meta_bias(p, 0)  # never signals: a third of the steps are forced
    drive = Driver(p, model, episode_length=6)
    for _ in range(24):
        drive.step()
    metrics = p.maybe_train(24)
    start, stop = p.buffer.newest_ready(SMALL["plan_update_size"])
    forced = p.buffer.forced[p.buffer.rows(start, stop)]
    assert 0 < forced.mean() < 1
    assert metrics["meta_policy_fraction"] == pytest.approx(1.0 - forced.mean())
    for key in ("meta_explained_variance", "meta_value_target_mean", "meta_value_target_std"):
        assert key in metrics and math.isfinite(metrics[key]), key


def test_return_normaliser_statistics_and_value_scale():
    stats = meta.ReturnStats(decay=0.9)
    stats.update(torch.tensor([1000.0, 3000.0]))  # the first batch sets them
    assert stats.mean.item() == 2000.0 and stats.var.item() == 1e6
    stats.update(torch.tensor([0.0, 0.0]))
    # the mixture 0.9 x {1000, 3000} + 0.1 x {0, 0}: mean 1800, variance
    # 0.9 x ((800^2 + 1200^2) / 2) + 0.1 x 1800^2 = 936,000 + 324,000 (the spread between the batches counts)
    assert stats.mean.item() == pytest.approx(1800.0) and stats.var.item() == pytest.approx(1.26e6)
    same = meta.ReturnStats(decay=0.5)
    for _ in range(20):  # batches that each hold one value, 0 or 10: the spread is all between batches
        same.update(torch.tensor([0.0]))
        same.update(torch.tensor([10.0]))
    assert same.var.item() > 20.0  # ~25 (variance of a fair 0/10 coin); an EMA of batch variances gives 0
    head = meta.MetaHead(4, 5, 8, 1e-3, return_norm=True)
    head.return_stats.update(torch.tensor([1000.0, 3000.0]))
    obs = torch.randn(3, 4)
    assert torch.allclose(head.value(obs), head.critic(obs) * 1000.0 + 2000.0)  # std sqrt(1e6), mean 2000
    assert "return_stats.mean" in head.state_dict()  # checkpointed with the head
    assert meta.MetaHead(4, 5, 8, 1e-3).return_stats is None  # off by default (as in the paper)


def test_meta_critic_with_the_normaliser_fits_large_returns_sooner():
    """Meta returns are thousands; a critic starting near 0 fits them slowly without the normaliser.
    The policy is pinned to GAE on the critic and the 0.02 trust region, the settings this stream was
    measured under: what is compared is the critic's fit, not where the policy takes the stream."""
    results = {}
    for norm in (False, True):
        torch.manual_seed(0)
        model = tiny_model()
        cfg = dict(SMALL, meta_return_norm=norm, meta_advantage="gae", meta_target_kl=0.02)
        p = planner.Planner(cfg, model[0].feat_dim, E, A)
        drive = Driver(p, model, episode_length=10)
        variances = []
        for step in range(1, 81):
            _, out = drive.step(train_step=step)
            if out:
                variances.append(out["meta_explained_variance"])
        results[norm] = variances
    assert len(results[True]) == len(results[False]) > 10
    late = lambda v: float(np.mean(v[-5:]))
    assert late(results[True]) > late(results[False])


def test_buffer_restores_a_checkpoint_from_before_the_forced_column():
    buffer = meta.MetaBuffer(8, 2, 1, 1.0, 1.0)
    for t in range(3):
        buffer.add(torch.zeros(2), 1, -1.0, True, True, 1.0, 1.0, False)
    state = buffer.state_dict()
    del state["forced"]
    restored = meta.MetaBuffer(8, 2, 1, 1.0, 1.0)
    restored.load_state_dict(state)
    assert restored.total == 3 and restored.forced[:3].tolist() == [0.0, 0.0, 0.0]


def test_every_ready_meta_transition_is_trained_even_when_an_episode_end_readies_l_at_once(monkeypatch):
    """plan_update_size = plan_train_every = 4 and L = 3: an episode end gives its last 3 steps their
    meta rewards at once, so up to 4 + 3 become ready between two updates. The windows reach back to
    the previous update's stop, so together they cover every transition from the first window on;
    the newest 4 alone skipped up to 3 at every episode end."""
    cfg = dict(SMALL, plan_update_size=4, plan_train_every=4, seq_length=3, buffer_minimum=8)
    model = tiny_model()
    p = planner.Planner(cfg, model[0].feat_dim, E, A)
    windows, fixed = [], []
    train = planner.meta.train_meta_head

    def record(head, buffer, window, *args, **kwargs):
        windows.append(window)
        fixed.append(buffer.newest_ready(cfg["plan_update_size"]))
        return train(head, buffer, window, *args, **kwargs)

    monkeypatch.setattr(planner.meta, "train_meta_head", record)
    drive = Driver(p, model, episode_length=10)
    for step in range(1, 80):
        drive.step(train_step=step)
    assert len(windows) > 10
    for previous, window in zip(windows, windows[1:]):
        assert window[0] == min(previous[1], window[1] - 4)  # no gap after the previous window
    sizes = [w[1] - w[0] for w in windows]
    assert min(sizes) == 4 and max(sizes) == 4 + 3  # up to 4 + L after an episode end
    skipped = [f[0] - w[1] for w, f in zip(windows, fixed[1:]) if f[0] > w[1]]
    assert len(skipped) >= 6 and max(skipped) == 3  # the fixed window: up to L skipped per episode end
