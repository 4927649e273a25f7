"""DreamerV3's learners: the world model and the actor-critic trained in imagination.

Shapes: training batches are batch-major ``[B, T, ...]``; imagined trajectories are time-major
``[H, N, ...]`` with N = B * T start states.
"""

from __future__ import annotations

import contextlib
import copy
from typing import Iterable, Mapping

import torch
from torch import nn

import networks

# --------------------------------------------------------------------------- pure math


def balanced_kl_loss(
    rep_kl: torch.Tensor, dyn_kl: torch.Tensor, free: float, dyn_scale: float, rep_scale: float
) -> torch.Tensor:
    """DreamerV3's KL balancing with free bits: dyn_scale * max(free, dyn) + rep_scale * max(free, rep).

    Clipping below at ``free`` nats removes the gradient of a term once it is small enough, so the
    model is not pushed to collapse the posterior onto the prior.
    """
    return dyn_scale * torch.clamp(dyn_kl, min=free) + rep_scale * torch.clamp(rep_kl, min=free)


def lambda_returns(reward: torch.Tensor, next_value: torch.Tensor, cont: torch.Tensor, lam: float) -> torch.Tensor:
    """TD(lambda) returns, time-major ``[T, ...]`` -> ``[T, ...]``.

    ``reward[t]`` and ``cont[t]`` (discount times continue probability) belong to the transition
    out of step t, ``next_value[t]`` is the critic's value of the state it reaches. The recursion
    R_t = reward_t + cont_t * ((1 - lam) * next_value_t + lam * R_{t+1}) starts from
    R_T = next_value_{T-1}, so lam = 0 gives one-step TD targets and lam = 1 discounted sums
    bootstrapped at the end.
    """
    returns = [None] * reward.shape[0]
    last = next_value[-1]
    for t in reversed(range(reward.shape[0])):
        last = reward[t] + cont[t] * ((1.0 - lam) * next_value[t] + lam * last)
        returns[t] = last
    return torch.stack(returns, 0)


class ReturnNormalizer(nn.Module):
    """EMA of the 5th and 95th return percentiles; scale = max(1, p95 - p5) (DreamerV3)."""

    def __init__(self, decay: float = 0.99, low: float = 0.05, high: float = 0.95):
        super().__init__()
        self.register_buffer("quantiles", torch.tensor([low, high]))
        self.register_buffer("ema", torch.zeros(2))
        self._decay = decay

    def update(self, returns: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Fold ``returns`` (any shape) into the EMA; return ``(offset, scale)`` after the update."""
        current = torch.quantile(returns.detach().flatten().float(), self.quantiles)
        self.ema.mul_(self._decay).add_((1.0 - self._decay) * current)
        return self.ema[0], torch.clamp(self.ema[1] - self.ema[0], min=1.0)


@contextlib.contextmanager
def frozen(*modules: nn.Module):
    """Parameters of ``modules`` need no gradient inside the block (inputs still get one)."""
    params = [p for m in modules for p in m.parameters()]
    flags = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, flag in zip(params, flags):
            p.requires_grad_(flag)


def clip_and_step(optimizer: torch.optim.Optimizer, params: Iterable[torch.Tensor], clip: float) -> torch.Tensor:
    """Clip the gradient norm and step -> the norm. A non-finite norm (a NaN or inf loss or
    gradient) skips the step: parameters and optimiser state stay as they were. The check is one
    host sync per optimiser step."""
    norm = torch.nn.utils.clip_grad_norm_(list(params), clip)
    if bool(torch.isfinite(norm)):
        optimizer.step()
    return norm


def autocast(device: torch.device, precision: int, cpu_precision: int = 32):
    """bfloat16 autocast on CUDA when ``precision`` is 16, on the CPU when ``cpu_precision`` is
    16; otherwise a no-op (fp32). Distributions and losses cast their inputs to fp32 themselves.
    The config's range check (``configuration.RANGES``) allows only 16 and 32."""
    if (device.type == "cuda" and precision == 16) or (device.type == "cpu" and cpu_precision == 16):
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


# --------------------------------------------------------------------------- world model


class WorldModel(nn.Module):
    """Encoder, RSSM, decoder and reward/continue heads, trained on replayed ``[B, T]`` sequences."""

    def __init__(self, obs_shapes: Mapping[str, tuple], action_dim: int, config):
        super().__init__()
        self.encoder = networks.MultiEncoder(obs_shapes, config.encoder)
        self.rssm = networks.RSSM(
            config.dyn_stoch,
            config.dyn_deter,
            config.dyn_hidden,
            config.dyn_discrete,
            action_dim,
            self.encoder.out_dim,
            config.dyn_rec_depth,
            config.act,
            config.norm,
            config.unimix_ratio,
            config.initial,
            config.dyn_mean_act,
            config.dyn_std_act,
            config.dyn_min_std,
        )
        feat = self.rssm.feat_dim
        unknown = set(config.grad_heads) - {"decoder", "reward", "cont", "entropy"}
        if unknown:
            raise ValueError(f"grad_heads names unknown heads {sorted(unknown)}; valid: decoder, reward, cont, entropy")
        self.heads = nn.ModuleDict(
            {
                "decoder": networks.MultiDecoder(feat, obs_shapes, config.decoder),
                "reward": networks.TwoHotHead(
                    feat, config.reward_head.layers, config.units, config.act, config.norm, config.reward_head.outscale
                ),
                "cont": networks.BernoulliHead(
                    feat, config.cont_head.layers, config.units, config.act, config.norm, config.cont_head.outscale
                ),
                # Predicts, from h_t alone, the information the step's observation will bring:
                # KL(q(z_t | h_t, x_t) || p(z_t | h_t)) in nats. The planner can score it instead of
                # H(p(z_t | h_t)) (plan_entropy_source: head). Only h_t is its input because only h_t
                # exists at planning time.
                "entropy": networks.TwoHotHead(
                    config.dyn_deter,
                    config.entropy_head.layers,
                    config.units,
                    config.act,
                    config.norm,
                    config.entropy_head.outscale,
                ),
            }
        )
        self.grad_heads = tuple(config.grad_heads)
        self.loss_scales = {
            "reward": config.reward_head.loss_scale,
            "cont": config.cont_head.loss_scale,
            "entropy": config.entropy_head.loss_scale,
        }
        self._kl = (config.kl_free, config.dyn_scale, config.rep_scale)
        self.optimizer = torch.optim.AdamW(
            self.parameters(), lr=config.model_lr, eps=config.opt_eps, weight_decay=config.weight_decay
        )
        self._grad_clip = config.grad_clip
        # the observation keys some network reads; preprocess converts no other uint8 key
        self._read_keys = frozenset(
            {
                *self.encoder.cnn_shapes,
                *self.encoder.mlp_shapes,
                *self.heads["decoder"].cnn_shapes,
                *self.heads["decoder"].mlp_shapes,
            }
        )

    def preprocess(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """uint8 images -> floats in [0, 1]; ``cont = 1 - is_terminal`` when the batch has it.

        uint8 keys that neither the encoder nor the decoder reads (DMC's ``image`` under a
        proprioceptive config) are left out: converting them cost a pass over every pixel per update.
        """
        data = {}
        for key, value in batch.items():
            if value.dtype == torch.uint8:
                if key in self._read_keys:
                    data[key] = value.float() / 255.0
            else:
                data[key] = value.float()
        if "is_terminal" in data:
            data["cont"] = 1.0 - data["is_terminal"]
        return data

    def loss(self, data: Mapping[str, torch.Tensor]):
        """-> ``(scalar loss, posterior states [B, T], metrics)``; ``data`` is preprocessed."""
        embed = self.encoder(data)
        post, prior = self.rssm.observe(embed, data["action"], data["is_first"])
        rep_kl, dyn_kl = self.rssm.kl_terms(post, prior)
        kl_loss = balanced_kl_loss(rep_kl, dyn_kl, *self._kl)
        feat = self.rssm.get_feat(post)
        losses = {}
        for name, head in self.heads.items():
            head_feat = feat if name in self.grad_heads else feat.detach()
            if name == "decoder":
                for key, dist in head(head_feat).items():
                    losses[key] = -dist.log_prob(data[key])
            elif name == "entropy":
                deter = post["deter"] if name in self.grad_heads else post["deter"].detach()
                losses[name] = -head(deter).log_prob(rep_kl.detach().unsqueeze(-1)) * self.loss_scales[name]
            else:
                target = data["reward"].unsqueeze(-1) if name == "reward" else data["cont"].unsqueeze(-1)
                losses[name] = -head(head_feat).log_prob(target) * self.loss_scales[name]
        model_loss = (sum(losses.values()) + kl_loss).mean()
        metrics = {f"{k}_loss": v.mean() for k, v in losses.items()}
        metrics.update(
            kl=rep_kl.mean(),
            kl_loss=kl_loss.mean(),
            prior_entropy=self.rssm.get_dist(prior).entropy().mean(),
            posterior_entropy=self.rssm.get_dist(post).entropy().mean(),
        )
        return model_loss, post, metrics

    @torch.no_grad()
    def open_loop(self, data: Mapping[str, torch.Tensor], context: int = 5) -> dict[str, torch.Tensor]:
        """Open-loop prediction, as DreamerV3's ``video_pred``: observe the first ``context`` steps
        of each ``[B, T]`` sequence (``data`` preprocessed), then imagine the rest from the
        recorded actions alone (prior samples, no observations).

        -> ``{key: [B, T, ...]}`` decoded means for every decoder key (observed steps
        reconstructed, later steps predicted), plus ``prior_entropy [B, T]`` (H(p(z|h)) along the
        same states) and ``reward [B, T]`` (the reward head's prediction).
        """
        if not 0 < context < data["action"].shape[1]:
            raise ValueError(f"open_loop: context ({context}) must lie in 1..T-1 (T = {data['action'].shape[1]})")
        embed = self.encoder({k: v[:, :context] for k, v in data.items()})
        post, _ = self.rssm.observe(embed, data["action"][:, :context], data["is_first"][:, :context])
        state = {k: v[:, -1] for k, v in post.items()}
        imagined = []
        for t in range(context, data["action"].shape[1]):
            state = self.rssm.img_step(state, data["action"][:, t])
            imagined.append(state)
        states = {k: torch.cat([post[k], torch.stack([s[k] for s in imagined], 1)], 1) for k in post}
        feat = self.rssm.get_feat(states)
        out = {key: dist.mode() for key, dist in self.heads["decoder"](feat).items()}
        out["prior_entropy"] = self.rssm.get_dist(self.rssm.prior_stats(states["deter"])).entropy()
        out["reward"] = self.heads["reward"](feat).mode().squeeze(-1)
        return out

    def train_step(self, data: Mapping[str, torch.Tensor], loss_fn=None, amp=contextlib.nullcontext):
        """One optimiser step -> ``(posterior states [B, T] detached, metrics)``."""
        with amp():
            model_loss, post, metrics = (loss_fn or self.loss)(data)
        self.optimizer.zero_grad(set_to_none=True)
        model_loss.backward()
        metrics["model_grad_norm"] = clip_and_step(self.optimizer, self.parameters(), self._grad_clip)
        metrics["model_loss"] = model_loss.detach()
        return {k: v.detach() for k, v in post.items()}, metrics


# --------------------------------------------------------------------------- actor-critic


class ImagBehavior(nn.Module):
    """Actor and critic trained on imagined rollouts of the world model (DreamerV3)."""

    def __init__(self, feat_dim: int, action_dim: int, config):
        super().__init__()
        actor, critic = config.actor, config.critic
        self.actor = networks.ActorHead(
            feat_dim,
            action_dim,
            actor.layers,
            config.units,
            config.act,
            config.norm,
            actor.dist,
            actor.min_std,
            actor.max_std,
            actor.unimix_ratio,
            actor.outscale,
        )
        if actor.std != ("learned" if actor.dist == "normal" else "none"):
            raise ValueError(
                f"actor.std must be 'learned' for the normal actor and 'none' for onehot, got '{actor.std}'"
            )
        self.critic = networks.TwoHotHead(
            feat_dim, critic.layers, config.units, config.act, config.norm, critic.outscale
        )
        self.slow_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.return_norm = ReturnNormalizer()
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=actor.lr, eps=actor.eps)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=critic.lr, eps=critic.eps)
        if config.imag_gradient not in ("dynamics", "reinforce", "both"):
            raise ValueError(f"imag_gradient must be dynamics, reinforce or both, got '{config.imag_gradient}'")
        self._cfg = dict(
            horizon=config.imag_horizon,
            discount=config.discount,
            lam=config.discount_lambda,
            gradient=config.imag_gradient,
            mix=config.imag_gradient_mix,
            entropy=actor.entropy,
            actor_clip=actor.grad_clip,
            critic_clip=critic.grad_clip,
            slow=critic.slow_target,
            slow_every=critic.slow_target_update,
            slow_fraction=critic.slow_target_fraction,
            normalise=config.reward_EMA,
        )
        self.updates = 0  # a Python int so the slow-critic schedule needs no device sync

    def get_extra_state(self):
        return {"updates": self.updates}

    def set_extra_state(self, state):
        self.updates = int(state["updates"])

    def imagine(self, rssm: networks.RSSM, start: Mapping[str, torch.Tensor], horizon: int):
        """Roll the actor through the prior from ``start [N]`` -> time-major ``[H, N, ...]``:
        features of the states visited (the start first), the actions taken from them, and the
        actions' log-probabilities (of the detached sample, before a bounded actor clips it to the
        action box: the score function of what was drawn) and entropies."""
        state = dict(start)
        feats, actions, log_probs, entropies = [], [], [], []
        for _ in range(horizon):
            feat = rssm.get_feat(state)
            policy = self.actor(feat.detach())
            action, drawn = policy.sample_with_score_point()
            feats.append(feat)
            actions.append(action)
            log_probs.append(policy.log_prob(drawn.detach()))
            entropies.append(policy.entropy())
            state = rssm.img_step(state, action)
        stack = lambda xs: torch.stack(xs, 0)
        return stack(feats), stack(actions), stack(log_probs), stack(entropies)

    def loss(self, world_model: WorldModel, start: Mapping[str, torch.Tensor], reward_fn=None):
        """Actor and critic losses from posterior ``start`` states ``[B, T]`` -> ``(actor, critic, metrics)``.

        ``reward_fn(feats [H, N, F], actions [H, N, A]) -> [H, N, 1]`` replaces the reward head's
        prediction (Plan2Explore's intrinsic reward); ``actions[t]`` is the action taken at ``feats[t]``.
        """
        c = self._cfg
        start = {k: v.reshape(-1, *v.shape[2:]).detach() for k, v in start.items()}
        with frozen(world_model, self.critic):
            feats, actions, log_probs, entropies = self.imagine(world_model.rssm, start, c["horizon"])
            if reward_fn is None:
                reward = world_model.heads["reward"](feats).mode()  # [H, N, 1]
            else:
                reward = reward_fn(feats, actions)  # [H, N, 1]
            cont = world_model.heads["cont"](feats).mean()  # [H, N, 1]
            value = self.critic(feats).mode()  # [H, N, 1]
        discount = c["discount"] * cont
        target = lambda_returns(reward[1:], value[1:], discount[1:], c["lam"])  # [H-1, N, 1]
        weights = torch.cumprod(torch.cat([torch.ones_like(discount[:1]), discount[:-1]], 0), 0).detach()
        if c["normalise"]:
            _, scale = self.return_norm.update(target)
        else:
            scale = torch.ones((), device=target.device)
        advantage = (target - value[:-1]) / scale
        if c["gradient"] == "dynamics":
            actor_objective = advantage
        else:
            reinforce = log_probs[:-1].unsqueeze(-1) * advantage.detach()
            # imag_gradient_mix weighs the dynamics gradient, as in dreamerv3-torch and DreamerV2.
            actor_objective = (
                reinforce if c["gradient"] == "reinforce" else (c["mix"] * advantage + (1.0 - c["mix"]) * reinforce)
            )
        actor_loss = -(weights[:-1] * (actor_objective + c["entropy"] * entropies[:-1].unsqueeze(-1))).mean()

        critic_dist = self.critic(feats[:-1].detach())
        critic_nll = -critic_dist.log_prob(target.detach())
        if c["slow"]:
            critic_nll = critic_nll - critic_dist.log_prob(self.slow_critic(feats[:-1].detach()).mode().detach())
        critic_loss = (weights[:-1].squeeze(-1) * critic_nll).mean()
        metrics = dict(
            actor_loss=actor_loss.detach(),
            critic_loss=critic_loss.detach(),
            actor_entropy=entropies.mean().detach(),
            imag_reward=reward.mean().detach(),
            imag_return=target.mean().detach(),
            imag_value=value.mean().detach(),
            return_scale=scale.detach(),
            return_p05=self.return_norm.ema[0].clone(),
            return_p95=self.return_norm.ema[1].clone(),
        )
        if self.actor.continuous:
            # The trap of a bounded Gaussian actor: a tanh mean at the bound passes almost no gradient
            # back, so once most states sit there the mode rarely recovers (results/cpu/sizing.md).
            with torch.no_grad():
                mode = self.actor(feats[0].detach()).mode()  # [N, A]: at the posterior starts
            metrics["actor_mode_saturated"] = (mode.abs() > 0.95).float().mean()
        return actor_loss, critic_loss, metrics

    def train_step(
        self,
        world_model: WorldModel,
        start: Mapping[str, torch.Tensor],
        loss_fn=None,
        amp=contextlib.nullcontext,
        reward_fn=None,
    ):
        with amp():
            actor_loss, critic_loss, metrics = (loss_fn or self.loss)(world_model, start, reward_fn)
        self.actor_opt.zero_grad(set_to_none=True)
        self.critic_opt.zero_grad(set_to_none=True)
        # The two losses share no parameters (the critic was frozen in the actor's graph), so one
        # backward fills both sets of gradients.
        (actor_loss + critic_loss).backward()
        metrics["actor_grad_norm"] = clip_and_step(self.actor_opt, self.actor.parameters(), self._cfg["actor_clip"])
        metrics["critic_grad_norm"] = clip_and_step(self.critic_opt, self.critic.parameters(), self._cfg["critic_clip"])
        self.updates += 1
        if self._cfg["slow"] and self.updates % self._cfg["slow_every"] == 0:
            self.update_slow_critic()
        return metrics

    @torch.no_grad()
    def update_slow_critic(self) -> None:
        mix = self._cfg["slow_fraction"]
        for slow, fast in zip(self.slow_critic.parameters(), self.critic.parameters()):
            slow.mul_(1.0 - mix).add_(mix * fast)
