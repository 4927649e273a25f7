"""The PPO core: GAE, the clipped surrogate, value and entropy terms, and a minibatch update.

Ground floor: imports torch only, so the meta-head (``planner.meta``) and a model-free PPO
baseline share it. Shapes are time-major ``[T, ...]`` for :func:`gae` (any trailing batch axes,
e.g. ``[T, envs]``) and flat ``[B, ...]`` for the losses and :func:`ppo_update`.

Choices the paper leaves open, made here and used by the meta-head:

* advantages are computed once per update (before the epochs), from the critic as it was then;
* advantages are normalised to zero mean and unit std per minibatch (``normalize_advantage``);
* the value loss is smooth-L1 (Huber, delta 1) against the GAE returns (``value_loss="mse"`` for
  0.5 * squared error); it is added with weight ``critic_coef``;
* the entropy bonus is ``-entropy_eps * mean(entropy)`` ("a naive entropy bonus").
"""

from __future__ import annotations

import math
from typing import Callable, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

# --------------------------------------------------------------------------- pure math


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    dones: torch.Tensor,
    gamma: float,
    lmbda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation, time-major ``[T, ...]`` -> ``(advantages, returns)``.

    ``rewards[t]`` is the reward of the transition out of step t, ``values[t]`` the critic's value
    of step t and ``next_values[t]`` its value of the step the transition reaches (usually
    ``values[t + 1]``, plus one bootstrap value for the last step). ``dones[t] = 1`` means the
    episode ended with that transition: neither the bootstrap value nor any later advantage
    reaches back across it::

        delta_t = r_t + gamma * (1 - d_t) * V(s_{t+1}) - V(s_t)
        A_t     = delta_t + gamma * lmbda * (1 - d_t) * A_{t+1},     A_T = 0
        returns = A + values

    The backward scan runs on the host in float64 (a Python loop over T, vectorised over the
    trailing axes); the results come back in ``values``' dtype and device.
    """
    shape = values.shape
    if not (rewards.shape == next_values.shape == dones.shape == shape):
        raise ValueError(
            f"gae: rewards {tuple(rewards.shape)}, values {tuple(shape)}, next_values "
            f"{tuple(next_values.shape)} and dones {tuple(dones.shape)} must have one shape"
        )
    to_np = lambda x: x.detach().to("cpu", torch.float64).numpy()
    reward, value, next_value = to_np(rewards), to_np(values), to_np(next_values)
    cont = 1.0 - to_np(dones.float())
    delta = reward + gamma * cont * next_value - value
    advantage = np.zeros_like(delta)
    last = np.zeros_like(delta[0]) if delta.shape[0] else None
    for t in range(delta.shape[0] - 1, -1, -1):
        last = delta[t] + gamma * lmbda * cont[t] * last
        advantage[t] = last
    adv = torch.as_tensor(advantage, dtype=values.dtype, device=values.device)
    return adv, adv + values.detach()


def masked_mean(x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of ``x [B]`` over the entries where ``mask [B]`` is 1 (all without a mask); 0 when none is."""
    if mask is None:
        return x.mean()
    return (x * mask).sum() / mask.sum().clamp(min=1.0)


def clipped_ppo_loss(
    new_log_prob: torch.Tensor,
    old_log_prob: torch.Tensor,
    advantage: torch.Tensor,
    clip_epsilon: float,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """PPO's clipped surrogate, as a loss to minimise (scalar):

        ratio = exp(new_log_prob - old_log_prob)
        loss  = -mean(min(ratio * A, clip(ratio, 1 - eps, 1 + eps) * A))

    the mean over the samples where ``mask`` is 1 (all without a mask).
    """
    ratio = torch.exp(new_log_prob - old_log_prob.detach())
    advantage = advantage.detach()
    surrogate = torch.minimum(ratio * advantage, ratio.clamp(1.0 - clip_epsilon, 1.0 + clip_epsilon) * advantage)
    return -masked_mean(surrogate, mask)


def value_loss(prediction: torch.Tensor, target: torch.Tensor, kind: str = "smooth_l1") -> torch.Tensor:
    """Critic regression loss (scalar): ``smooth_l1`` (Huber, delta 1) or ``mse`` (0.5 * squared error)."""
    target = target.detach()
    if kind == "smooth_l1":
        return F.smooth_l1_loss(prediction, target)
    if kind == "mse":
        return 0.5 * F.mse_loss(prediction, target)
    raise ValueError(f"value_loss kind must be smooth_l1 or mse, got '{kind}'")


def entropy_bonus(entropy: torch.Tensor, entropy_eps: float, mask: torch.Tensor | None = None) -> torch.Tensor:
    """The entropy term of the loss (scalar): ``-entropy_eps * mean(entropy)`` (over ``mask``)."""
    return -entropy_eps * masked_mean(entropy, mask)


def normalize(x: torch.Tensor, eps: float = 1e-8, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Zero mean, unit std (population std) over the entries where ``mask`` is 1 (all without
    one); fewer than two such entries map to 0."""
    if mask is None:
        if x.numel() < 2:
            return torch.zeros_like(x)
        return (x - x.mean()) / (x.std(unbiased=False) + eps)
    count = mask.sum()
    mean = (x * mask).sum() / count.clamp(min=1.0)
    std = (((x - mean) ** 2 * mask).sum() / count.clamp(min=1.0)).sqrt()
    return torch.where(count >= 2, (x - mean) / (std + eps), torch.zeros_like(x))


# --------------------------------------------------------------------------- networks


def mlp(in_dim: int, out_dim: int, num_cells: int = 256, layers: int = 2, out_gain: float = 1.0) -> nn.Sequential:
    """``layers`` x (Linear(num_cells) -> ReLU), then Linear(out_dim); He (kaiming-normal) init.

    The output layer is He-initialised too and then scaled by ``out_gain`` (a small gain keeps a
    policy's initial logits close to its output bias).
    """
    blocks: list[nn.Module] = []
    dim = in_dim
    for _ in range(layers):
        linear = nn.Linear(dim, num_cells)
        nn.init.kaiming_normal_(linear.weight, nonlinearity="relu")
        nn.init.zeros_(linear.bias)
        blocks += [linear, nn.ReLU()]
        dim = num_cells
    out = nn.Linear(dim, out_dim)
    nn.init.kaiming_normal_(out.weight, nonlinearity="linear")
    with torch.no_grad():
        out.weight.mul_(out_gain)
    nn.init.zeros_(out.bias)
    return nn.Sequential(*blocks, out)


class ValueNet(nn.Module):
    """Critic: ``obs [B, D] -> value [B]`` (an :func:`mlp` with one output)."""

    def __init__(self, in_dim: int, num_cells: int = 256, layers: int = 2):
        super().__init__()
        self.net = mlp(in_dim, 1, num_cells, layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs).squeeze(-1)


def adam(parameters, lr: float, **kwargs) -> torch.optim.Adam:
    """Adam with the fused kernel where the parameters' device has one (CPU, CUDA), else the default."""
    parameters = list(parameters)
    fused = all(p.device.type in ("cpu", "cuda") and p.dtype.is_floating_point for p in parameters)
    return torch.optim.Adam(parameters, lr=lr, fused=fused or None, **kwargs)


# --------------------------------------------------------------------------- update


Optimizers = torch.optim.Optimizer | Sequence[torch.optim.Optimizer]


def ppo_update(
    actor: Callable[[torch.Tensor], torch.distributions.Distribution],
    critic: Callable[[torch.Tensor], torch.Tensor],
    optimizer: Optimizers,
    batch: Mapping[str, torch.Tensor],
    num_epochs: int,
    sub_batch_size: int,
    clip_epsilon: float,
    entropy_eps: float,
    critic_coef: float = 1.0,
    value_loss_kind: str = "smooth_l1",
    normalize_advantage: bool = True,
    max_grad_norm: float | None = None,
    parameters: Sequence[torch.Tensor] | None = None,
    generator: torch.Generator | None = None,
    should_stop: Callable[[], bool] | None = None,
    target_kl: float | None = None,
    policy_parameters: Sequence[torch.Tensor] | None = None,
    kl_overshoot: str = "undo",
    kl_obs: torch.Tensor | None = None,
) -> dict[str, float]:
    """Minibatch epochs of clipped PPO on one batch -> mean metrics over all minibatches.

    ``batch`` holds flat ``[B, ...]`` tensors: ``obs``, ``action``, ``log_prob`` (of the action
    under the policy that collected it), ``advantage`` and ``return`` (e.g. from :func:`gae`).
    ``actor(obs)`` returns a distribution with ``log_prob(action) [B]`` and ``entropy() [B]``;
    ``critic(obs)`` returns ``[B]`` values. ``optimizer`` is one optimiser over both networks or
    a sequence of them (e.g. separate actor and critic Adams); all are stepped on the summed loss
    ``policy + critic_coef * value + entropy term``. Each epoch visits every sample once in a
    fresh random order, in minibatches of ``sub_batch_size`` (the last one may be smaller).
    ``max_grad_norm`` clips the gradient norm over ``parameters`` (default: every parameter the
    optimisers hold).

    Returns floats: ``policy_loss``, ``value_loss``, ``entropy``, ``approx_kl`` (mean of
    old - new log-prob), ``clip_fraction`` (share of ratios outside 1 +- eps), ``minibatches``.
    One host synchronisation, at the end (and one per minibatch with ``target_kl``).

    ``should_stop()`` is asked between epochs: when it is true the update ends there (a stop
    request from SIGTERM need not wait for the remaining epochs).

    ``batch`` may hold ``policy_mask [B]`` (1 = the action was the policy's decision): masked-out
    samples train the critic only; the surrogate, the entropy bonus, the advantage normalisation
    and the ratio metrics use the masked-in samples of each minibatch (a minibatch with none
    trains the critic alone).

    ``target_kl`` (None or <= 0: off) stops the *policy* early: before each minibatch step, if the
    KL from the policy as it was before this update to the current one, exact
    (``torch.distributions.kl_divergence``) and averaged over the minibatch's states, already
    exceeds ``target_kl``, the policy takes no more steps in this update; the critic finishes its
    epochs alone (it has its own parameters). The step that crosses the target is the last, so one
    update moves the policy by about ``target_kl`` plus one step, not by whatever 30 epochs of Adam
    make of one batch. Why exact and not the sampled ``approx_kl``: over a window of 32 samples the
    sampled estimate is noisy and often negative, so a stop on it let the policy sharpen by 0.6
    nats of entropy while reading 0.02 (scripts/studies/meta_bandit.py). With
    ``policy_parameters`` (the actor's own parameters; the meta-head passes them) the check also
    runs *after* each step, on the whole batch, and a step that took the policy past ``target_kl``
    is undone (those parameters restored; the step is not counted): one Adam step at lr 3e-3 on a
    3,334-feature input moved the meta policy by up to 3.8 nats of KL, so a check before steps
    alone does not bound an update. ``kl_overshoot`` (:data:`KL_OVERSHOOTS`) says what happens to
    that step: ``undo`` restores the parameters; ``backtrack`` searches back along it, as TRPO's
    line search does, for the largest fraction that stays within ``target_kl`` (first about
    sqrt(target / KL), KL being about quadratic in a small step, then halving, at most
    :data:`BACKTRACK_TRIES` tries; none within: undone). Where every update's first step
    overshoots (a large input and Adam's fixed step size), ``undo`` never moves the policy at
    all; ``backtrack`` moves it by up to ``target_kl`` each update. ``kl_obs [M, ...]``: more states
    the after-step check bounds the move on: the check then takes the larger of the KL averaged over
    the batch's states and that averaged over ``kl_obs``. A trust region on the batch's states
    alone leaves the policy free to move elsewhere: on the meta-head's 3,334-feature input an update
    that moved 32 states' policy by <= 0.005 nats moved the 500 states of its stream by up to 0.05
    on average (scripts/studies/meta_bandit.py); the meta-head passes its newest stored states. CleanRL and
    Stable-Baselines3 stop the whole update on the sampled estimate; the critic continues here so
    that its learning does not depend on how fast the policy moves. Extra metrics:
    ``policy_steps`` (minibatch steps the policy took), ``kl_stopped`` (1/0) and, with a target,
    ``kl_move`` (the exact KL of the last minibatch the policy was checked on) and, with
    ``policy_parameters``, ``step_fraction`` (the share of the overshooting step kept: 0 undone, 1
    when no step overshot). The ratio metrics
    average over the minibatches the policy stepped on (all, without a stop).
    """
    if kl_overshoot not in KL_OVERSHOOTS:
        raise ValueError(f"kl_overshoot must be one of {', '.join(KL_OVERSHOOTS)}, got {kl_overshoot!r}")
    optimizers = [optimizer] if isinstance(optimizer, torch.optim.Optimizer) else list(optimizer)
    if parameters is None:
        parameters = [p for opt in optimizers for group in opt.param_groups for p in group["params"]]
    size = batch["obs"].shape[0]
    if size == 0:
        raise ValueError("ppo_update got an empty batch")
    device = batch["obs"].device
    sub = max(1, min(int(sub_batch_size), size))
    sums = torch.zeros(5, device=device)  # policy, value, entropy, approx KL, clip fraction
    value_sum = torch.zeros((), device=device)
    count = policy_count = 0
    policy_on, stopped = True, False
    use_target = target_kl is not None and target_kl > 0
    kl_move = math.nan
    step_fraction = 1.0
    if use_target:
        with torch.no_grad():
            reference = actor(batch["obs"])  # the policy before this update, at every state
            wide_reference = None if kl_obs is None else actor(kl_obs)

        def measure() -> float:
            """The after-step check's KL: over the batch's states, and the larger of that and the
            mean over ``kl_obs`` when given (one host sync)."""
            kl = torch.distributions.kl_divergence(reference, actor(batch["obs"]))
            kl = masked_mean(kl, batch.get("policy_mask"))
            if wide_reference is not None:
                kl = torch.maximum(kl, torch.distributions.kl_divergence(wide_reference, actor(kl_obs)).mean())
            return float(kl)

    for epoch in range(num_epochs):
        if epoch and should_stop is not None and should_stop():
            break
        order = torch.randperm(size, generator=generator).to(device)
        for start in range(0, size, sub):
            index = order[start : start + sub]
            obs = batch["obs"][index]
            mask = batch["policy_mask"][index] if "policy_mask" in batch else None
            value = value_loss(critic(obs), batch["return"][index], value_loss_kind)
            loss = None
            if policy_on:
                old_log_prob = batch["log_prob"][index]
                advantage = batch["advantage"][index]
                if normalize_advantage:
                    advantage = normalize(advantage, mask=mask)
                dist = actor(obs)
                new_log_prob = dist.log_prob(batch["action"][index])
                entropy = dist.entropy()
                log_ratio = (new_log_prob - old_log_prob).detach()
                kl = masked_mean(-log_ratio, mask)
                if use_target:
                    with torch.no_grad():
                        kl_move = float(
                            masked_mean(
                                torch.distributions.kl_divergence(_index_distribution(reference, index), dist), mask
                            )
                        )
                if use_target and kl_move > target_kl:
                    policy_on, stopped = False, True  # this minibatch trains the critic only
                else:
                    policy = clipped_ppo_loss(new_log_prob, old_log_prob, advantage, clip_epsilon, mask=mask)
                    loss = policy + critic_coef * value + entropy_bonus(entropy, entropy_eps, mask=mask)
                    with torch.no_grad():
                        clipped = ((log_ratio.exp() - 1.0).abs() > clip_epsilon).float()
                        last_sums = torch.stack(
                            [
                                policy.detach(),
                                value.detach(),
                                masked_mean(entropy.detach(), mask),
                                kl,
                                masked_mean(clipped, mask),
                            ]
                        )
                        sums += last_sums
                    policy_count += 1
            if loss is None:
                loss = critic_coef * value
            for opt in optimizers:
                opt.zero_grad(set_to_none=True)
            loss.backward()
            if max_grad_norm is not None and max_grad_norm > 0:
                nn.utils.clip_grad_norm_(parameters, max_grad_norm)
            rollback = policy_on and use_target and policy_parameters is not None
            if rollback:
                saved = [p.detach().clone() for p in policy_parameters]
            for opt in optimizers:
                opt.step()  # Adam skips parameters without a gradient (the actor's, once stopped)
            if rollback:
                with torch.no_grad():
                    after = measure()
                    if after > target_kl:  # this step overshot: the policy is done after it
                        policy_on, stopped = False, True
                        step_fraction = 0.0
                        if kl_overshoot == "backtrack":
                            step_fraction, after = _backtrack(measure, policy_parameters, saved, after, target_kl)
                        if step_fraction == 0.0:
                            for p, old_value in zip(policy_parameters, saved):
                                p.copy_(old_value)
                            policy_count -= 1
                            sums -= last_sums
                        else:
                            kl_move = after
                    else:
                        kl_move = after
            value_sum += value.detach()
            count += 1
    means = (sums / policy_count).tolist() if policy_count else [math.nan] * 5
    names = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")
    metrics = dict(zip(names, means))
    metrics["value_loss"] = float(value_sum) / max(1, count)
    metrics["minibatches"] = float(count)
    metrics["policy_steps"] = float(policy_count)
    metrics["kl_stopped"] = float(stopped)
    if use_target:
        metrics["kl_move"] = kl_move
        if policy_parameters is not None:
            metrics["step_fraction"] = step_fraction
    return metrics


KL_OVERSHOOTS = ("undo", "backtrack")
BACKTRACK_TRIES = 12


def _backtrack(
    measure: Callable[[], float],
    parameters: Sequence[torch.Tensor],
    saved: Sequence[torch.Tensor],
    kl_full: float,
    target_kl: float,
) -> tuple[float, float]:
    """Move ``parameters`` (now ``saved + step``) back to ``saved + fraction * step`` for the largest
    tried fraction whose KL (``measure()``, from the policy the update started from) is within
    ``target_kl`` -> (fraction, its KL).
    Fractions: min(0.5, sqrt(target / kl_full)) * 0.9 (KL is about quadratic in a small step; 0.5
    when ``kl_full`` is infinite, a probability driven to 0), then halving. ``(0.0, kl_full)`` when none is within: the caller restores ``saved``."""
    steps = [p.detach() - s for p, s in zip(parameters, saved)]
    fraction = 0.9 * min(0.5, math.sqrt(target_kl / kl_full)) if math.isfinite(kl_full) else 0.5
    for _ in range(BACKTRACK_TRIES):
        for p, s, d in zip(parameters, saved, steps):
            p.copy_(s + fraction * d)
        kl = measure()
        if kl <= target_kl:
            return fraction, kl
        fraction *= 0.5
    return 0.0, kl_full


def _index_distribution(
    dist: torch.distributions.Distribution, index: torch.Tensor
) -> torch.distributions.Distribution:
    """The batch entries ``index`` of a distribution over ``[B]`` states (Categorical, Normal and
    Independent wrappers of them: the kinds PPO heads here use)."""
    if isinstance(dist, torch.distributions.Categorical):
        return torch.distributions.Categorical(logits=dist.logits[index])
    if isinstance(dist, torch.distributions.Normal):
        return torch.distributions.Normal(dist.loc[index], dist.scale[index])
    if isinstance(dist, torch.distributions.Independent):
        return torch.distributions.Independent(
            _index_distribution(dist.base_dist, index), dist.reinterpreted_batch_ndims
        )
    raise TypeError(f"target_kl supports Categorical, Normal and Independent policies, got {type(dist).__name__}")


def explained_variance(prediction: torch.Tensor, target: torch.Tensor) -> float:
    """1 - Var(target - prediction) / Var(target); nan when the target is constant."""
    var = target.var(unbiased=False)
    if float(var) == 0.0:
        return math.nan
    return float(1.0 - (target - prediction).var(unbiased=False) / var)
