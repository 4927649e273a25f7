"""The PPO core (planner/ppo.py): GAE and the clipped loss against hand-computed values, and an
update that moves a policy toward the advantaged action."""

import math

import pytest
import torch

from planner import meta, ppo


def test_gae_matches_hand_computed_values_and_dones_cut_bootstrapping():
    rewards = torch.tensor([1.0, 2.0, 3.0])
    values = torch.tensor([0.5, 1.0, 1.5])
    next_values = torch.tensor([1.0, 1.5, 2.0])
    dones = torch.tensor([0.0, 1.0, 0.0])
    adv, ret = ppo.gae(rewards, values, next_values, dones, gamma=0.9, lmbda=0.8)
    # delta = r + 0.9 (1 - d) V' - V = [1.4, 1.0, 3.3]; A2 = 3.3; A1 = 1.0 (done: no A2);
    # A0 = 1.4 + 0.72 * 1.0 = 2.12.
    assert torch.allclose(adv, torch.tensor([2.12, 1.0, 3.3]), atol=1e-6)
    assert torch.allclose(ret, torch.tensor([2.62, 2.0, 4.8]), atol=1e-6)


def test_gae_lambda_limits_and_trailing_axes():
    torch.manual_seed(0)
    rewards, values = torch.randn(5, 3), torch.randn(5, 3)
    next_values = torch.cat([values[1:], torch.randn(1, 3)])  # V(s_{t+1}) plus one bootstrap value
    dones = torch.zeros(5, 3)
    dones[2, 1] = 1.0
    # lambda 0: one-step TD errors.
    adv0, _ = ppo.gae(rewards, values, next_values, dones, 0.9, 0.0)
    assert torch.allclose(adv0, rewards + 0.9 * (1 - dones) * next_values - values, atol=1e-6)
    # lambda 1, no dones in column 0: discounted reward sum bootstrapped at the end, minus V.
    _, ret1 = ppo.gae(rewards, values, next_values, dones, 0.9, 1.0)
    expected = next_values[-1, 0]
    for t in reversed(range(5)):
        expected = rewards[t, 0] + 0.9 * expected
    assert math.isclose(float(ret1[0, 0]), float(expected), rel_tol=1e-5)
    # column 1 ends an episode at t = 2: returns before it do not see rewards after it.
    _, ret_cut = ppo.gae(rewards, values, next_values, dones, 0.9, 1.0)
    assert math.isclose(float(ret_cut[2, 1]), float(rewards[2, 1]), rel_tol=1e-5)


def test_gae_rejects_mismatched_shapes():
    with pytest.raises(ValueError):
        ppo.gae(torch.zeros(3), torch.zeros(3), torch.zeros(2), torch.zeros(3), 0.9, 0.9)


def test_clipped_ppo_loss_values_and_gradients():
    ratios = torch.tensor([1.5, 0.5, 1.5, 0.5])
    advantage = torch.tensor([1.0, 1.0, -1.0, -1.0])
    old = torch.zeros(4)
    new = torch.log(ratios).requires_grad_(True)
    loss = ppo.clipped_ppo_loss(new, old, advantage, clip_epsilon=0.2)
    # min(r A, clip(r) A) = [min(1.5, 1.2), min(.5, .8), min(-1.5, -1.2), min(-.5, -.8)]
    #                     = [1.2, 0.5, -1.5, -0.8]; loss = -mean = 0.15.
    assert math.isclose(float(loss.detach()), 0.15, abs_tol=1e-6)
    loss.backward()
    # Clipped terms carry no gradient; unclipped ones d(-r A / 4)/d log r = -r A / 4.
    assert torch.allclose(new.grad, torch.tensor([0.0, -0.125, 0.375, 0.0]), atol=1e-6)


def test_value_loss_and_entropy_bonus():
    prediction, target = torch.tensor([0.0, 0.0]), torch.tensor([0.5, 3.0])
    # Huber (delta 1): 0.5 * 0.25 = 0.125 and 3 - 0.5 = 2.5 -> mean 1.3125.
    assert math.isclose(float(ppo.value_loss(prediction, target)), 1.3125, abs_tol=1e-6)
    assert math.isclose(float(ppo.value_loss(prediction, target, "mse")), 0.5 * (0.25 + 9.0) / 2, abs_tol=1e-6)
    assert math.isclose(float(ppo.entropy_bonus(torch.tensor([1.0, 3.0]), 0.1)), -0.2, abs_tol=1e-6)
    with pytest.raises(ValueError):
        ppo.value_loss(prediction, target, "l3")


def test_mlp_is_he_initialised():
    torch.manual_seed(0)
    net = ppo.mlp(400, 3, num_cells=256)
    first = net[0].weight.detach()
    assert math.isclose(float(first.std()), math.sqrt(2.0 / 400), rel_tol=0.05)
    assert float(net[0].bias.detach().abs().max()) == 0.0


def test_ppo_update_moves_the_policy_toward_the_advantaged_action():
    torch.manual_seed(0)
    obs_dim, actions = 4, 3
    actor, critic = _bandit_policy(obs_dim, actions), ppo.ValueNet(obs_dim, 32)
    opts = (ppo.adam(actor.parameters(), 3e-3), ppo.adam(critic.parameters(), 3e-3))
    obs = torch.randn(256, obs_dim)
    with torch.no_grad():
        dist = actor(obs)
        action = dist.sample()
        log_prob = dist.log_prob(action)
        before = dist.probs[:, 1].mean()
    advantage = (action == 1).float() * 2.0 - 1.0
    batch = {
        "obs": obs,
        "action": action,
        "log_prob": log_prob,
        "advantage": advantage,
        "return": torch.full((256,), 5.0),
    }
    metrics = ppo.ppo_update(
        actor, critic, opts, batch, num_epochs=4, sub_batch_size=64, clip_epsilon=0.2, entropy_eps=0.0
    )
    with torch.no_grad():
        after = actor(obs).probs[:, 1].mean()
    assert after > before + 0.05
    assert metrics["minibatches"] == 16.0
    assert set(metrics) >= {"policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"}
    assert all(math.isfinite(v) for v in metrics.values())


def _bandit_policy(obs_dim: int, actions: int):
    class Policy(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.net = ppo.mlp(obs_dim, actions, 32)

        def forward(self, obs):
            return torch.distributions.Categorical(logits=self.net(obs))

    return Policy()


def _one_sided_batch(actor, size=64, obs_dim=4):
    obs = torch.randn(size, obs_dim)
    with torch.no_grad():
        dist = actor(obs)
        action = dist.sample()
        log_prob = dist.log_prob(action)
    advantage = (action == 1).float() * 2.0 - 1.0
    return {
        "obs": obs,
        "action": action,
        "log_prob": log_prob,
        "advantage": advantage,
        "return": torch.full((size,), 5.0),
    }


def test_target_kl_stops_the_policy_but_not_the_critic():
    """Without a stop, 30 epochs at a large lr move the policy far past the clip; with target_kl the
    policy takes steps only while its approx KL is below the target, and the critic takes all 30."""
    kls = {}
    for target in (None, 0.01):
        torch.manual_seed(0)
        actor, critic = _bandit_policy(4, 3), ppo.ValueNet(4, 32)
        opts = (ppo.adam(actor.parameters(), 1e-2), ppo.adam(critic.parameters(), 1e-2))
        batch = _one_sided_batch(actor)
        critic_before = [p.clone() for p in critic.parameters()]
        metrics = ppo.ppo_update(
            actor,
            critic,
            opts,
            batch,
            num_epochs=30,
            sub_batch_size=64,
            clip_epsilon=0.2,
            entropy_eps=0.0,
            target_kl=target,
        )
        with torch.no_grad():
            kls[target] = float((batch["log_prob"] - actor(batch["obs"]).log_prob(batch["action"])).mean())
        assert metrics["minibatches"] == 30.0  # the critic's steps
        assert any(not torch.equal(a, b) for a, b in zip(critic_before, critic.parameters()))
        if target is None:
            assert metrics["policy_steps"] == 30.0 and metrics["kl_stopped"] == 0.0
        else:
            assert 1.0 <= metrics["policy_steps"] < 30.0 and metrics["kl_stopped"] == 1.0
            assert metrics["kl_move"] > target  # the check that stopped it
    assert kls[None] > 10 * kls[0.01] and kls[0.01] < 0.1


def test_target_kl_measures_this_updates_move_not_the_distance_to_the_acting_policy():
    """The stop compares with the policy as the update found it (exact KL over the batch's states):
    stale behaviour log-probs (the acting policy far from this one) do not stop it, and the policy
    ends within the target plus one step of where it started."""
    torch.manual_seed(0)
    actor, critic = _bandit_policy(4, 3), ppo.ValueNet(4, 32)
    opts = (ppo.adam(actor.parameters(), 1e-2), ppo.adam(critic.parameters(), 1e-2))
    batch = _one_sided_batch(actor)
    with torch.no_grad():
        start = actor(batch["obs"]).logits.clone()
    batch["log_prob"] = batch["log_prob"] + 1.0
    metrics = ppo.ppo_update(
        actor, critic, opts, batch, num_epochs=30, sub_batch_size=64, clip_epsilon=0.2, entropy_eps=0.0, target_kl=0.02
    )
    assert 1.0 <= metrics["policy_steps"] < 30.0 and metrics["kl_move"] > 0.02
    with torch.no_grad():
        moved = torch.distributions.kl_divergence(
            torch.distributions.Categorical(logits=start), actor(batch["obs"])
        ).mean()
    assert float(moved) < 0.2  # one Adam step of lr 1e-2 past 0.02, not 30


def _trust_region_update(actor, critic, opts, batch, target, kl_overshoot, kl_obs=None):
    """30 epochs of one minibatch, no entropy bonus, the trust region checked after every step."""
    return ppo.ppo_update(
        actor,
        critic,
        opts,
        batch,
        num_epochs=30,
        sub_batch_size=64,
        clip_epsilon=0.2,
        entropy_eps=0.0,
        target_kl=target,
        policy_parameters=list(actor.parameters()),
        kl_overshoot=kl_overshoot,
        kl_obs=kl_obs,
    )


def _overshooting_update(kl_overshoot: str, target: float = 0.005):
    """One update whose very first policy step (Adam at lr 0.5) lands far past ``target``."""
    torch.manual_seed(0)
    actor, critic = _bandit_policy(4, 3), ppo.ValueNet(4, 32)
    opts = (ppo.adam(actor.parameters(), 0.5), ppo.adam(critic.parameters(), 1e-2))
    batch = _one_sided_batch(actor)
    with torch.no_grad():
        start = actor(batch["obs"])
    metrics = _trust_region_update(actor, critic, opts, batch, target, kl_overshoot)
    with torch.no_grad():
        moved = float(torch.distributions.kl_divergence(start, actor(batch["obs"])).mean())
        toward = float(actor(batch["obs"]).probs[:, 1].mean() - start.probs[:, 1].mean())
    return metrics, moved, toward


def test_an_overshooting_first_step_is_undone_or_backtracked_to_the_trust_region():
    """Where the first step overshoots, ``undo`` leaves the policy exactly where it was (no progress,
    ever, if every update's first step does so); ``backtrack`` keeps a fraction of it that lands
    within the target, in the step's direction (toward the advantaged action 1)."""
    metrics, moved, toward = _overshooting_update("undo")
    assert metrics["policy_steps"] == 0.0 and metrics["kl_stopped"] == 1.0 and metrics["step_fraction"] == 0.0
    assert moved == 0.0
    metrics, moved, toward = _overshooting_update("backtrack")
    assert metrics["policy_steps"] == 1.0 and metrics["kl_stopped"] == 1.0
    assert 0.0 < metrics["step_fraction"] < 0.5
    assert 0.0 < moved <= 0.005 and metrics["kl_move"] == pytest.approx(moved, rel=1e-4)
    assert moved > 0.005 / 16  # near the boundary (KL ~ quadratic: one halving quarters it), not a vanishing step
    assert toward > 0.0
    with pytest.raises(ValueError, match="kl_overshoot must be one of undo, backtrack"):
        _overshooting_update("shrink")


@pytest.mark.parametrize("kl_overshoot", ["undo", "backtrack"])
def test_the_trust_region_bounds_the_move_on_the_states_it_is_given(kl_overshoot):
    """Measured on the batch's states only, an update may move the policy far more elsewhere (here on
    states 10x as large); with ``kl_obs`` it stays within the target there, and on the batch too."""
    target = 0.01
    far = 10.0 * torch.randn(256, 4, generator=torch.Generator().manual_seed(1))
    moved = {}
    for where in ("batch", "far"):
        torch.manual_seed(0)
        actor, critic = _bandit_policy(4, 3), ppo.ValueNet(4, 32)
        opts = (ppo.adam(actor.parameters(), 2e-3), ppo.adam(critic.parameters(), 1e-2))
        batch = _one_sided_batch(actor)
        with torch.no_grad():
            before, before_batch = actor(far), actor(batch["obs"])
        _trust_region_update(actor, critic, opts, batch, target, kl_overshoot, far if where == "far" else None)
        with torch.no_grad():
            moved[where] = float(torch.distributions.kl_divergence(before, actor(far)).mean())
            on_batch = float(torch.distributions.kl_divergence(before_batch, actor(batch["obs"])).mean())
        assert on_batch <= target
    assert moved["batch"] > 3 * target, moved  # the batch's trust region let the far states move
    assert 0.0 <= moved["far"] <= target, moved


def test_backtrack_lands_on_the_line_between_the_old_and_the_new_parameters():
    """The kept parameters are old + fraction x step exactly, fraction from sqrt(target / KL) then halving."""
    torch.manual_seed(0)
    actor = _bandit_policy(4, 3)
    obs = torch.randn(16, 4)
    with torch.no_grad():
        reference = actor(obs)

    def measure():
        return float(torch.distributions.kl_divergence(reference, actor(obs)).mean())

    params = list(actor.parameters())
    saved = [p.detach().clone() for p in params]
    step = [0.3 * torch.randn_like(p) for p in params]
    with torch.no_grad():
        for p, d in zip(params, step):
            p.add_(d)
        kl_full = measure()
        fraction, kl = ppo._backtrack(measure, params, saved, kl_full, target_kl=0.01)
    first = 0.9 * min(0.5, math.sqrt(0.01 / kl_full)) if math.isfinite(kl_full) else 0.5
    tries = [first * 0.5**k for k in range(ppo.BACKTRACK_TRIES)]
    assert 0.01 < kl_full < math.inf and any(fraction == pytest.approx(t) for t in tries), (kl_full, fraction)
    assert 0.0 < kl <= 0.01
    for p, s, d in zip(params, saved, step):
        assert torch.allclose(p, s + fraction * d, atol=1e-6)


def test_running_norm_matches_the_statistics_of_everything_folded_in():
    torch.manual_seed(0)
    data = torch.randn(100, 3) * torch.tensor([1.0, 10.0, 0.1]) + torch.tensor([5.0, -3.0, 0.0])
    norm = meta.RunningNorm(3, clip=10.0)
    assert torch.equal(norm(data[:2]), data[:2])  # nothing seen: the identity
    for chunk in (data[:1], data[1:33], data[33:]):  # uneven batches: the same exact statistics
        norm.update(chunk)
    assert float(norm.count) == 100
    assert torch.allclose(norm.mean, data.mean(0), atol=1e-5)
    assert torch.allclose(norm.var, data.var(0, unbiased=False), rtol=1e-4)
    out = norm(data)
    assert torch.allclose(out.mean(0), torch.zeros(3), atol=1e-4)
    assert torch.allclose(out.std(0, unbiased=False), torch.ones(3), atol=1e-3)
    far = norm(torch.tensor([[1e6, 0.0, 0.0]]))
    assert far[0, 0] == 10.0  # clipped
    head = meta.MetaHead(3, 5, 8, 1e-3, obs_norm=True)
    assert {"obs_norm.mean", "obs_norm.m2", "obs_norm.count", "obs_norm.seen_until"} <= set(head.state_dict())
    head.obs_norm.update(data)
    assert torch.allclose(head.policy(data).logits, head.actor(head.obs_norm(data)).logits)


def test_train_meta_head_folds_each_new_transition_into_the_statistics_once():
    torch.manual_seed(0)
    dim = 6
    head = meta.MetaHead(dim, 5, 16, 1e-3, obs_norm=True)
    buffer = meta.MetaBuffer(256, dim, seq_length=2, rew_multiplier=1.0, ent_multiplier=1.0)
    rows = torch.randn(40, dim) * 3 + 1
    for t in range(40):
        buffer.add(
            rows[t : t + 1],
            action=t % 5,
            log_prob=-1.6,
            implemented=False,
            forced=False,
            entropy=1.0,
            reward=0.0,
            done=t == 39,
        )
    meta.train_meta_head(head, buffer, (30, 40), 0.99, 0.95, 2, 8, 0.2, 0.1)
    assert int(head.obs_norm.seen_until) == 40 and float(head.obs_norm.count) == 40  # all stored, not the window
    assert torch.allclose(head.obs_norm.mean, rows.mean(0), atol=1e-5)
    metrics = meta.train_meta_head(head, buffer, (30, 40), 0.99, 0.95, 2, 8, 0.2, 0.1)
    assert float(head.obs_norm.count) == 40  # nothing new: nothing folded in twice
    assert {"entropy_final", "approx_kl_final"} <= set(metrics)


def _bandit_buffer(head: meta.MetaHead, steps: int = 200) -> meta.MetaBuffer:
    """A buffer of ``steps`` transitions acted by ``head`` (6 features), whose entropy grows with
    the chosen action (index / 4 nats)."""
    generator = torch.Generator().manual_seed(1)
    buffer = meta.MetaBuffer(256, 6, seq_length=2, rew_multiplier=1.0, ent_multiplier=1.0)
    obs = torch.randn(steps, 6, generator=generator)
    with torch.no_grad():
        policy = head.policy(obs)
        actions = torch.multinomial(policy.probs, 1, generator=generator).squeeze(1)
        log_probs = policy.log_prob(actions)
    for t in range(steps):
        action = int(actions[t])
        buffer.add(obs[t : t + 1], action, float(log_probs[t]), False, False, 10.0 + action / 4.0, 0.0, t == steps - 1)
    return buffer


@pytest.mark.parametrize("advantage", ["gae", "reward"])
def test_meta_advantage_reward_makes_the_policy_update_independent_of_the_critic(advantage):
    """With meta_advantage reward the policy's advantage is the meta reward itself: two heads that
    differ only in their critics take the same policy step; under gae the critic's values enter it."""
    heads = []
    for critic_seed in (0, 1):
        torch.manual_seed(0)
        head = meta.MetaHead(6, 5, 16, 1e-3)
        torch.manual_seed(100 + critic_seed)
        for p in head.critic.parameters():
            torch.nn.init.normal_(p, std=3.0)  # two very different critics
        heads.append(head)
    for head in heads:
        torch.manual_seed(7)  # the same minibatch order
        meta.train_meta_head(head, _bandit_buffer(head), (0, 199), 0.99, 0.0, 3, 64, 0.2, 0.0, advantage=advantage)
    same = all(torch.equal(a, b) for a, b in zip(heads[0].actor.parameters(), heads[1].actor.parameters()))
    assert same == (advantage == "reward")


def test_meta_advantage_reward_pushes_toward_the_action_that_pays():
    torch.manual_seed(0)
    head = meta.MetaHead(6, 5, 16, 1e-2)
    buffer = _bandit_buffer(head)
    before = head.policy(buffer.obs[:199]).probs.mean(0)
    for _ in range(10):  # act, then learn from what was acted (PPO's clip bounds a step from one batch)
        buffer = _bandit_buffer(head)
        meta.train_meta_head(head, buffer, (0, 199), 0.99, 0.0, 4, 64, 0.2, 0.0, advantage="reward")
    after = head.policy(buffer.obs[:199]).probs.mean(0)
    index = torch.arange(5.0)
    # the entropy grew with the action's index (each meta reward also holds the next two choices)
    assert float((after * index).sum()) > float((before * index).sum()) + 0.3
    assert float(after[3:].sum()) > float(before[3:].sum()) + 0.2
    with pytest.raises(ValueError, match="advantage must be one of gae, reward"):
        meta.train_meta_head(head, buffer, (0, 199), 0.99, 0.0, 1, 64, 0.2, 0.0, advantage="critic")
