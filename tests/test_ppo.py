"""The PPO core (planner/ppo.py): GAE and the clipped loss against hand-computed values, and an
update that moves a policy toward the advantaged action."""

import math

import pytest
import torch

from planner import ppo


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
    next_values = torch.cat([values[1:], torch.randn(1, 3)])   # V(s_{t+1}) plus one bootstrap value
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

    class Policy(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.net = ppo.mlp(obs_dim, actions, 32)

        def forward(self, obs):
            return torch.distributions.Categorical(logits=self.net(obs))

    actor, critic = Policy(), ppo.ValueNet(obs_dim, 32)
    opts = (ppo.adam(actor.parameters(), 3e-3), ppo.adam(critic.parameters(), 3e-3))
    obs = torch.randn(256, obs_dim)
    with torch.no_grad():
        dist = actor(obs)
        action = dist.sample()
        log_prob = dist.log_prob(action)
        before = dist.probs[:, 1].mean()
    advantage = (action == 1).float() * 2.0 - 1.0
    batch = {"obs": obs, "action": action, "log_prob": log_prob, "advantage": advantage,
             "return": torch.full((256,), 5.0)}
    metrics = ppo.ppo_update(actor, critic, opts, batch, num_epochs=4, sub_batch_size=64, clip_epsilon=0.2,
                             entropy_eps=0.0)
    with torch.no_grad():
        after = actor(obs).probs[:, 1].mean()
    assert after > before + 0.05
    assert metrics["minibatches"] == 16.0
    assert set(metrics) >= {"policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"}
    assert all(math.isfinite(v) for v in metrics.values())
