"""The pure math against hand-computed values."""

import math

import pytest
import torch

import distributions as D
import models


def test_symlog_symexp_values_and_inverse():
    x = torch.tensor([-10.0, -1.0, 0.0, 1.0, 10.0])
    expected = torch.tensor([-math.log(11), -math.log(2), 0.0, math.log(2), math.log(11)])
    assert torch.allclose(D.symlog(x), expected)
    assert torch.allclose(D.symexp(D.symlog(x)), x, atol=1e-5)
    assert torch.allclose(D.symexp(torch.tensor([math.log(3)])), torch.tensor([2.0]))


def test_twohot_encode_splits_weight_between_neighbours():
    bins = torch.tensor([-1.0, 0.0, 1.0, 2.0])
    target = D.twohot_encode(torch.tensor([0.25, 2.0, -5.0, 1.0]), bins)
    assert torch.allclose(target[0], torch.tensor([0.0, 0.75, 0.25, 0.0]))
    assert torch.allclose(target[1], torch.tensor([0.0, 0.0, 0.0, 1.0]))
    assert torch.allclose(target[2], torch.tensor([1.0, 0.0, 0.0, 0.0]))  # clipped to the end bin
    assert torch.allclose(target[3], torch.tensor([0.0, 0.0, 1.0, 0.0]))
    assert torch.allclose(target.sum(-1), torch.ones(4))


def test_twohot_round_trip_through_symlog_bins():
    bins = torch.linspace(-20, 20, 255)
    values = torch.tensor([-1234.5, -3.0, -0.01, 0.0, 0.7, 42.0, 9000.0])
    encoded = D.twohot_encode(D.symlog(values), bins)
    decoded = D.symexp(D.twohot_decode(encoded, bins))
    assert torch.allclose(decoded, values, rtol=1e-4, atol=1e-4)


def test_symlog_twohot_log_prob_equals_the_dense_two_hot_cross_entropy():
    """log_prob takes the two nonzero terms only: it must equal the cross-entropy against
    twohot_encode's dense target, in value and in gradient, inside and outside the bin range
    and where the target broadcasts against the logits."""
    torch.manual_seed(0)
    bins = torch.linspace(-20, 20, 255)
    logits = torch.randn(6, 5, 1, 255, requires_grad=True)
    x = torch.cat(
        [D.symexp(torch.randn(6, 4, 1) * 5), torch.tensor([1e12, -1e12, 0.0, 3.0, -7.5, 20.0]).reshape(6, 1, 1)], 1
    )
    dense = lambda: (D.twohot_encode(D.symlog(x), bins) * torch.log_softmax(logits, -1)).sum(-1).sum(-1)
    expected = dense()
    (grad_expected,) = torch.autograd.grad(expected.sum(), logits)
    got = D.SymlogTwoHot(logits, bins).log_prob(x)
    (grad_got,) = torch.autograd.grad(got.sum(), logits)
    assert got.shape == expected.shape == (6, 5)
    assert torch.allclose(got, expected, atol=1e-5) and torch.allclose(grad_got, grad_expected, atol=1e-6)
    one_target = D.SymlogTwoHot(logits, bins).log_prob(x[:1, :1])  # [1, 1, 1] against [6, 5, 1, K]
    assert one_target.shape == (6, 5)
    assert torch.allclose(
        one_target,
        (D.twohot_encode(D.symlog(x[:1, :1]), bins) * torch.log_softmax(logits, -1)).sum(-1).sum(-1),
        atol=1e-5,
    )


def test_symlog_twohot_distribution_log_prob_is_cross_entropy():
    bins = torch.tensor([-1.0, 0.0, 1.0])
    logits = torch.tensor([[0.0, 1.0, 2.0]]).unsqueeze(-2)  # [1, 1, 3]
    dist = D.SymlogTwoHot(logits, bins)
    x = D.symexp(torch.tensor([[0.5]]))  # symlog(x) = 0.5 -> half on bin 0.0, half on bin 1.0
    log_softmax = torch.log_softmax(torch.tensor([0.0, 1.0, 2.0]), -1)
    expected = 0.5 * log_softmax[1] + 0.5 * log_softmax[2]
    assert torch.allclose(dist.log_prob(x), expected.reshape(1))
    probs = torch.softmax(torch.tensor([0.0, 1.0, 2.0]), -1)
    expected_bin = float(probs[2] - probs[0])  # -1 p0 + 0 p1 + 1 p2 = 0.575 > 0
    assert torch.allclose(dist.mean(), torch.tensor([[math.exp(expected_bin) - 1.0]]))  # symexp of it


def test_unimix_mixes_one_percent_uniform():
    logits = torch.tensor([[100.0, 0.0, 0.0, 0.0]])
    probs = D.unimix_probs(logits, 0.01)
    assert torch.allclose(probs, torch.tensor([[0.99 + 0.0025, 0.0025, 0.0025, 0.0025]]), atol=1e-6)
    assert torch.allclose(D.unimix_probs(logits, 0.0), torch.softmax(logits, -1))


def test_categorical_entropy_and_kl():
    uniform = torch.full((4,), 0.25)
    assert math.isclose(D.categorical_entropy(uniform).item(), math.log(4), rel_tol=1e-6)
    p, q = torch.tensor([0.5, 0.5]), torch.tensor([0.25, 0.75])
    expected = 0.5 * math.log(0.5 / 0.25) + 0.5 * math.log(0.5 / 0.75)
    assert math.isclose(D.categorical_kl(p, q).item(), expected, rel_tol=1e-6)


def test_onehot_entropy_sums_over_latents():
    logits = torch.zeros(2, 3, 5)  # 3 latents of 5 classes, uniform
    dist = D.OneHotCategorical(logits, unimix=0.01, event_dims=1)
    assert torch.allclose(dist.entropy(), torch.full((2,), 3 * math.log(5)))


def test_balanced_kl_with_free_bits():
    rep = torch.tensor([0.5, 2.0, 3.0])
    dyn = torch.tensor([0.5, 2.0, 3.0])
    loss = models.balanced_kl_loss(rep, dyn, free=1.0, dyn_scale=0.5, rep_scale=0.1)
    assert torch.allclose(loss, torch.tensor([0.6 * 1.0, 0.6 * 2.0, 0.6 * 3.0]))
    # Below the free bits there is no gradient.
    rep_g = torch.tensor([0.5, 2.0], requires_grad=True)
    models.balanced_kl_loss(rep_g, torch.tensor([0.5, 2.0]), 1.0, 0.5, 0.1).sum().backward()
    assert torch.allclose(rep_g.grad, torch.tensor([0.0, 0.1]))


def test_lambda_returns_hand_computed():
    reward = torch.tensor([1.0, 2.0, 3.0])
    next_value = torch.tensor([10.0, 20.0, 30.0])
    cont = torch.tensor([0.5, 0.5, 0.5])
    # lam = 0: one-step TD targets r + c * v'.
    assert torch.allclose(models.lambda_returns(reward, next_value, cont, 0.0), torch.tensor([6.0, 12.0, 18.0]))
    # lam = 1: discounted sums bootstrapped with the last value: R2 = 3 + .5*30 = 18, R1 = 2 + .5*18 = 11, R0 = 6.5.
    assert torch.allclose(models.lambda_returns(reward, next_value, cont, 1.0), torch.tensor([6.5, 11.0, 18.0]))
    # lam = 0.5: R2 = 18; R1 = 2 + .5*(.5*20 + .5*18) = 11.5; R0 = 1 + .5*(.5*10 + .5*11.5) = 6.375.
    assert torch.allclose(models.lambda_returns(reward, next_value, cont, 0.5), torch.tensor([6.375, 11.5, 18.0]))


def test_return_normalizer_percentile_ema():
    norm = models.ReturnNormalizer(decay=0.99)
    returns = torch.arange(101, dtype=torch.float32)  # 5th percentile 5, 95th 95
    offset, scale = norm.update(returns)
    assert torch.allclose(norm.ema, torch.tensor([0.05, 0.95]))
    assert math.isclose(offset.item(), 0.05, rel_tol=1e-5)
    assert scale.item() == 1.0  # 0.9 range is clipped up to 1
    for _ in range(2000):
        offset, scale = norm.update(returns)
    assert math.isclose(offset.item(), 5.0, rel_tol=1e-3)
    assert math.isclose(scale.item(), 90.0, rel_tol=1e-3)


@pytest.mark.parametrize("name", ["onehot", "normal", "gaussian", "twohot", "bernoulli", "mse"])
def test_distribution_interface(name):
    torch.manual_seed(0)
    if name == "onehot":
        dist = D.OneHotCategorical(torch.randn(4, 3, 5), 0.01, event_dims=1)
        batch = (4,)
    elif name == "normal":
        dist = D.BoundedNormal(torch.randn(4, 2), torch.randn(4, 2), 0.1, 1.0)
        batch = (4,)
    elif name == "gaussian":
        dist = D.GaussianLatent(torch.randn(4, 6), torch.rand(4, 6) + 0.1)
        batch = (4,)
    elif name == "twohot":
        dist = D.SymlogTwoHot(torch.randn(4, 1, 255), torch.linspace(-20, 20, 255))
        batch = (4,)
    elif name == "bernoulli":
        dist = D.Bernoulli(torch.randn(4, 1))
        batch = (4,)
    else:
        dist = D.MSE(torch.randn(4, 2, 2, 3), event_dims=3)
        batch = (4,)
    for method in ("sample", "mode", "mean", "entropy"):
        assert callable(getattr(dist, method))
    x = dist.sample()
    assert dist.log_prob(x).shape == batch
    assert dist.entropy().shape == batch
    assert dist.mode().shape == x.shape == dist.mean().shape


def test_bounded_normal_samples_stay_in_bounds_and_gaussian_entropy():
    dist = D.BoundedNormal(torch.full((1000, 1), 5.0), torch.zeros(1000, 1), 0.1, 1.0)
    sample = dist.sample()
    assert sample.min() >= -1.0 and sample.max() <= 1.0
    std = 0.9 * torch.sigmoid(torch.tensor(2.0)) + 0.1
    assert torch.allclose(dist.entropy()[0], 0.5 * torch.log(2 * math.pi * math.e * std**2))


def test_onehot_samples_follow_the_probabilities():
    torch.manual_seed(0)
    probs = torch.tensor([0.1, 0.2, 0.7, 0.0])
    dist = D.OneHotCategorical(torch.log(probs.clamp_min(1e-30)).expand(20000, 4), unimix=0.0)
    sample = dist.sample()
    assert torch.all(sample.sum(-1) == 1)
    assert torch.allclose(sample.mean(0), probs, atol=0.01)
    assert sample[:, 3].sum() == 0  # a zero-probability class is never drawn


def test_onehot_without_unimix_stays_finite_at_a_saturated_logit():
    logits = torch.tensor([[200.0, 0.0, -5.0]])  # softmax underflows the other classes to 0 in float32
    dist = D.OneHotCategorical(logits, unimix=0.0)
    assert dist.probs[0, 1].item() == 0.0
    chosen, other = torch.tensor([[1.0, 0.0, 0.0]]), torch.tensor([[0.0, 1.0, 0.0]])
    assert dist.log_prob(chosen).item() == pytest.approx(0.0, abs=1e-6)
    assert dist.log_prob(other).item() == pytest.approx(-200.0)
    assert torch.isfinite(dist.entropy()).all() and dist.entropy().item() == pytest.approx(0.0, abs=1e-6)
    mixed = D.OneHotCategorical(logits, unimix=0.01)  # with unimix: log of the mixed probabilities
    assert mixed.log_prob(other).item() == pytest.approx(math.log(0.01 / 3), rel=1e-5)


def test_bounded_normal_rescales_out_of_range_samples_like_dreamerv3_torch():
    """absmax: x * sg(1 / max(|x|, 1)) -> value sign(x) outside [-1, 1], gradient scaled by 1 / |x|
    (a straight-through clip would pass a gradient of 1); inside the range the sample is untouched."""
    for shift, inside in ((3.0, False), (0.0, True)):
        dist = D.BoundedNormal(torch.zeros(1, 1), torch.full((1, 1), -10.0), 0.1, 1.0)  # std ~ min_std 0.1
        dist.loc = torch.full((1, 1), shift, requires_grad=True)
        torch.manual_seed(1)
        sample = dist.sample()
        torch.manual_seed(1)
        raw = shift + dist.std * torch.randn(1, 1)
        (grad,) = torch.autograd.grad(sample.sum(), dist.loc)
        if inside:
            assert sample.item() == pytest.approx(raw.item()) and grad.item() == pytest.approx(1.0)
        else:
            assert sample.item() == pytest.approx(1.0)
            assert grad.item() == pytest.approx(1.0 / raw.item(), rel=1e-5) and grad.item() < 0.4


def test_a_bounded_normal_takes_its_score_at_the_unbounded_draw():
    """The same action as sample() from the same random numbers, and a score point x with
    E[d log N(x; 0, s) / ds] = E[x^2 - 1] = 0 at s = 1. At the bounded action the same expectation is
    E[min(x^2, 1)] - 1 = P(|x| < 1) - 2 phi(1) + P(|x| > 1) - 1 = -0.4839 (by hand): the bias that
    pushed the maze actor's std to its maximum under REINFORCE."""
    dist = D.BoundedNormal(torch.zeros(400_000, 1), torch.zeros(400_000, 1), 1.0, 1.0)  # mean 0, std 1
    torch.manual_seed(5)
    action, drawn = dist.sample_with_score_point()
    torch.manual_seed(5)
    assert torch.equal(dist.sample(), action)
    assert action.abs().max() <= 1.0 < drawn.abs().max()
    torch.testing.assert_close(action, drawn.clamp(-1.0, 1.0))
    assert (drawn**2 - 1).mean().item() == pytest.approx(0.0, abs=0.01)
    inside = math.erf(1 / math.sqrt(2))
    assert (action**2 - 1).mean().item() == pytest.approx(
        inside - 2 * math.exp(-0.5) / math.sqrt(2 * math.pi) + (1 - inside) - 1, abs=0.01
    )
    onehot = D.OneHotCategorical(torch.zeros(3, 4))
    sample, point = onehot.sample_with_score_point()
    assert sample is point


def test_reinforce_with_an_advantage_that_no_action_changes_moves_the_actor_by_noise_only(monkeypatch):
    """REINFORCE is unbiased: E[grad log pi(x)] = 0, so an advantage the actions cannot change (here a
    reward of 1 every step, a critic of 0 and a continuation of 1, hand-set) gives the actor a
    gradient of sampling noise only. Taken at the clipped action (the bug that pinned every maze actor
    at its bounds), the same advantage gives a large one: the check below fails if imagine() reverts."""
    import tools

    config = tools.load_config(["tiny"], _VECTOR + ["--imag_gradient", "reinforce", "--actor.entropy", "0"])
    wm, start = _posterior_starts(config, 2)
    start = {k: v[:1, :1].expand(1, 4096, *v.shape[2:]).contiguous() for k, v in start.items()}
    behavior = models.ImagBehavior(wm.rssm.feat_dim, 2, config)
    with torch.no_grad():
        behavior.actor.mlp.out.weight.zero_()
        behavior.actor.mlp.out.bias.copy_(torch.tensor([0.5, -0.5, 0.0, 0.0]))  # means +-0.46, stds 0.89
        for head in (behavior.critic.mlp.out, wm.heads["cont"].mlp.out):
            head.weight.zero_()
        behavior.critic.mlp.out.bias.zero_()  # uniform bins: a value of 0
        wm.heads["cont"].mlp.out.bias.fill_(20.0)  # continuation 1
    reward_fn = lambda feats, actions: torch.ones(*feats.shape[:-1], 1)

    def bias_gradient():
        torch.manual_seed(11)
        actor_loss, _, _ = behavior.loss(wm, start, reward_fn=reward_fn)
        return torch.autograd.grad(actor_loss, behavior.actor.mlp.out.bias)[0]

    unbiased = bias_gradient()
    original = D.BoundedNormal.sample_with_score_point
    monkeypatch.setattr(D.BoundedNormal, "sample_with_score_point", lambda self: (original(self)[0],) * 2)
    at_the_bound = bias_gradient()
    # seeded: [0.022, 0.014, -0.001, 0.004] against [0.32, -0.29, 0.11, 0.12] (mean, mean, std, std)
    assert at_the_bound.abs().min() > 0.05
    assert unbiased.norm() < 0.15 * at_the_bound.norm(), (unbiased, at_the_bound)


_VECTOR = [
    "--encoder.mlp_keys",
    ".*",
    "--encoder.cnn_keys",
    "$^",
    "--decoder.mlp_keys",
    ".*",
    "--decoder.cnn_keys",
    "$^",
]


def _posterior_starts(config, action_dim: int):
    """A tiny vector world model (seeded) and its posterior states ``[2, 4]`` on random data."""
    torch.manual_seed(0)
    wm = models.WorldModel({"position": (2,)}, action_dim, config)
    data = wm.preprocess(
        {
            "position": torch.randn(2, 4, 2),
            "action": torch.rand(2, 4, action_dim) * 2 - 1,
            "reward": torch.randn(2, 4),
            "is_first": torch.zeros(2, 4),
            "is_terminal": torch.zeros(2, 4),
        }
    )
    _, post, _ = wm.loss(data)
    return wm, {k: v.detach() for k, v in post.items()}


def _actor_gradient(config, behavior_setup):
    """The actor's flat loss gradient on ``_posterior_starts`` after ``behavior_setup(behavior)``
    changes the ImagBehavior; every call builds the same weights and draws the same imagined
    samples (both seeded) -> ``(gradient, metrics)``."""
    wm, start = _posterior_starts(config, 1)
    behavior = models.ImagBehavior(wm.rssm.feat_dim, 1, config)
    behavior_setup(behavior)
    torch.manual_seed(3)
    actor_loss, _, metrics = behavior.loss(wm, start)
    grads = torch.autograd.grad(actor_loss, list(behavior.actor.parameters()))
    return torch.cat([g.flatten() for g in grads]), metrics


def test_imag_gradient_mix_weighs_the_dynamics_gradient():
    """dreamerv3-torch: actor_target = mix * dynamics + (1 - mix) * reinforce."""
    import tools

    config = tools.load_config(["tiny"], _VECTOR)

    def actor_grad(gradient, mix):
        return _actor_gradient(config, lambda behavior: behavior._cfg.update(gradient=gradient, mix=mix))[0]

    dynamics, reinforce = actor_grad("dynamics", 0.0), actor_grad("reinforce", 0.0)
    assert not torch.allclose(dynamics, reinforce, atol=1e-6)
    assert torch.allclose(actor_grad("both", 1.0), dynamics, atol=1e-6)
    assert torch.allclose(actor_grad("both", 0.0), reinforce, atol=1e-6)
    assert torch.allclose(actor_grad("both", 0.5), 0.5 * (dynamics + reinforce), atol=1e-6)


def test_reinforce_gradient_is_the_advantage_over_the_return_scale():
    """DreamerV3 (paper v2, JAX code): log pi(a) x sg((R - v) / max(1, S)) for every action type, so
    the actor's gradient does not grow with the reward scale against the fixed entropy weight.
    dreamerv3-torch's reinforce uses the raw R - v (results/parity/README.md); that would make the
    two gradients below equal."""
    import tools

    config = tools.load_config(["tiny"], _VECTOR + ["--imag_gradient", "reinforce", "--actor.entropy", "0"])

    def actor_grad(ema_high):
        gradient, metrics = _actor_gradient(
            config, lambda behavior: behavior.return_norm.ema.copy_(torch.tensor([0.0, ema_high]))
        )
        return gradient, metrics["return_scale"].item()

    (unscaled, scale_one), (scaled, scale_big) = actor_grad(0.0), actor_grad(1000.0)
    assert scale_one == 1.0 and scale_big > 900.0  # the EMA moves 1% towards this batch's spread
    assert unscaled.abs().max() > 1e-4
    torch.testing.assert_close(scaled * scale_big, unscaled, rtol=1e-4, atol=1e-7)


def test_actor_mode_saturated_counts_the_dimensions_whose_tanh_mean_is_at_the_bound():
    """A hand-set actor (output weights zero, the bias sets the raw means) with a mode of tanh(3) =
    0.995 in one of three dimensions and tanh(1) = 0.76 in the others: 1/3 of every state's
    dimensions are saturated (|mode| > 0.95), whatever the features; a discrete actor logs nothing."""
    import tools

    config = tools.load_config(["tiny"], _VECTOR)
    wm, start = _posterior_starts(config, 3)
    behavior = models.ImagBehavior(wm.rssm.feat_dim, 3, config)
    with torch.no_grad():
        behavior.actor.mlp.out.weight.zero_()
        behavior.actor.mlp.out.bias.copy_(torch.tensor([3.0, -1.0, 1.0, 0.0, 0.0, 0.0]))  # raw means, raw stds
    _, _, metrics = behavior.loss(wm, start)
    assert metrics["actor_mode_saturated"].item() == pytest.approx(1 / 3)
    discrete = tools.load_config(["tiny"], _VECTOR + ["--actor.dist", "onehot", "--actor.std", "none"])
    _, _, metrics = models.ImagBehavior(wm.rssm.feat_dim, 3, discrete).loss(wm, start)
    assert "actor_mode_saturated" not in metrics


def test_mse_log_prob_and_its_gradient_by_hand():
    """-sum of squared errors over the event axes, gradient -2 (pred - target); the target broadcasts."""
    pred = torch.tensor([[[0.5, -1.0], [2.0, 0.0]]], requires_grad=True)  # [1, 2, 2], event_dims 2
    target = torch.tensor([[1.0, 1.0], [1.0, 1.0]])
    log_prob = D.MSE(pred, event_dims=2).log_prob(target)
    assert log_prob.shape == (1,) and log_prob.item() == -(0.25 + 4.0 + 1.0 + 1.0)
    log_prob.sum().backward()
    assert pred.grad.tolist() == [[[1.0, 4.0], [-2.0, 2.0]]]
    symlog = D.MSE(torch.zeros(3, 1), event_dims=1, symlog=True).log_prob(torch.tensor([[math.e - 1.0]] * 3))
    assert torch.allclose(symlog, torch.full((3,), -1.0))  # symlog(e - 1) = 1


def test_bernoulli_log_prob_sums_its_event_axes_by_hand():
    """The decoder's binary vectors: -BCE summed over event_dims; logits 0 -> log 0.5 per entry."""
    logits = torch.tensor([[[0.0, 0.0], [math.log(3.0), -math.log(3.0)]]])  # [1, 2, 2]
    target = torch.tensor([[[1.0, 0.0], [1.0, 1.0]]])
    two = D.Bernoulli(logits, event_dims=2)
    expected = 2 * math.log(0.5) + math.log(0.75) + math.log(0.25)
    assert two.log_prob(target).shape == (1,) and two.log_prob(target).item() == pytest.approx(expected)
    one = D.Bernoulli(logits)  # the continue head's default
    assert one.log_prob(target).shape == (1, 2)
    assert one.log_prob(target)[0, 1].item() == pytest.approx(math.log(0.75) + math.log(0.25))
    assert two.entropy().item() == pytest.approx(2 * math.log(2) + 2 * -(0.75 * math.log(0.75) + 0.25 * math.log(0.25)))
