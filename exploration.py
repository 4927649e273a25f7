"""Exploration behaviours: which action the agent takes while collecting training data.

Each behaviour maps a posterior feature ``[B, F]`` to an action ``[B, A]`` (``act``) and learns
from the world model's posteriors of a replayed batch (``update``; a no-op for ``Greedy`` and
``Random``).

``Plan2Explore`` (Sekar et al. 2020, as in dreamerv3-torch's exploration.py) trains an ensemble of
``disag_models`` MLPs to predict a ``disag_target`` of the posterior ``disag_offset`` steps ahead,
and an actor-critic of its own in imagination on the ensemble's disagreement. ``NoveltyEnsemble``
is that ensemble and its training alone: what the planner scores candidates with when it plans with
the disagreement (``plan_entropy_source: disagreement``, ``plan_novelty_weight``). Shapes: training
batches are batch-major ``[B, T, ...]``; imagined trajectories time-major ``[H, N, ...]``.
"""

from __future__ import annotations

import contextlib
import math
from typing import Callable, Mapping

import torch
import torch.nn.functional as F
from gymnasium import spaces
from torch import nn

import configuration
import models
import networks


class Greedy:
    """Sample the task actor (DreamerV3's default: its entropy bonus does the exploring)."""

    def __init__(self, behavior: models.ImagBehavior):
        self._behavior = behavior

    def act(self, feat: torch.Tensor) -> torch.Tensor:
        return self._behavior.actor(feat).sample()

    def update(self, world_model, post, data, loss_fn=None, amp=contextlib.nullcontext) -> dict[str, torch.Tensor]:
        return {}


class Random:
    """Uniform actions: uniform in [-1, 1] for boxes, a uniform one-hot for discrete actions."""

    def __init__(self, action_space: spaces.Box):
        self._discrete = bool(getattr(action_space, "discrete", False))
        self._dim = int(action_space.shape[0])

    def act(self, feat: torch.Tensor) -> torch.Tensor:
        batch = feat.shape[0]
        if self._discrete:
            index = torch.randint(0, self._dim, (batch,), device=feat.device)
            return torch.nn.functional.one_hot(index, self._dim).float()
        return torch.rand(batch, self._dim, device=feat.device) * 2.0 - 1.0

    def update(self, world_model, post, data, loss_fn=None, amp=contextlib.nullcontext) -> dict[str, torch.Tensor]:
        return {}


# --------------------------------------------------------------------------- Plan2Explore: pure parts


DISAG_TARGETS = ("stoch", "deter", "embed", "feat")


def target_size(target: str, rssm: networks.RSSM, embed_dim: int) -> int:
    """Size of the ensemble's prediction: ``stoch`` S*K (S for Gaussian latents), ``deter`` D,
    ``embed`` the encoder's output, ``feat`` S*K + D (dreamerv3-torch writes S + D here)."""
    sizes = {"stoch": rssm.stoch_flat, "deter": rssm.deter, "embed": embed_dim, "feat": rssm.feat_dim}
    if target not in sizes:
        raise configuration.ConfigError(f"disag_target must be one of {', '.join(DISAG_TARGETS)}, got '{target}'")
    return sizes[target]


def disagreement(preds: torch.Tensor, log: bool) -> torch.Tensor:
    """Ensemble spread: ``preds [M, ..., D]`` -> ``[..., 1]``, the standard deviation across the M
    models (unbiased, as torch.std), averaged over the D target dimensions; its log when ``log``
    (floored at 1e-8 first, so that heads that agree exactly give log(1e-8), not -inf).

    One pass over the members, one ``[..., D]`` slice at a time, on their deviations from the
    first member (the shifted-data variance: exact zero where the members agree, no cancellation
    beyond the spread's own scale), instead of ``preds.std(0)``: torch reduces over a leading
    dimension ~10x slower on CPU (the function alone at ``[10, 16, 256, 256]``, one thread of an AMD
    EPYC: 454 ms forward against ~40 ms; a whole update, ``scripts/bench_update.py --configs deep_sea
    plan2explore``: 1.39 -> 1.08 s)."""
    first, *others = preds.float().unbind(0)
    total = torch.zeros_like(first)
    squares = torch.zeros_like(first)
    for member in others:
        deviation = member - first
        total = total + deviation
        squares = torch.addcmul(squares, deviation, deviation)
    count = len(others) + 1
    variance = (squares - total.square() / count) / (count - 1)
    spread = variance.clamp_min(0.0).sqrt().mean(-1, keepdim=True)
    return torch.log(spread.clamp_min(1e-8)) if log else spread


def training_pairs(
    feat: torch.Tensor, target: torch.Tensor, action: torch.Tensor | None, is_first: torch.Tensor, offset: int
):
    """The ensemble's training pairs from replayed sequences -> ``(inputs, targets, mask)``.

    ``feat [B, T, F]``, ``target [B, T, D]``, ``action [B, T, A]`` (the replay's convention: the
    action that led to each step) or None, ``is_first [B, T]``. The input at step t is ``feat[t]``
    (with ``action[t + 1]``, the action taken *at* t, when given: the one imagination pairs with
    ``feat[t]``), the target ``target[t + offset]``. ``mask [B, n]`` is 0 where an episode starts
    in (t, t + offset]: replayed sequences cross episode boundaries, and across one the target is
    not a consequence of the input. n = T - offset, or T - max(offset, 1) with actions.
    """
    length = feat.shape[1]
    n = length - (max(offset, 1) if action is not None else offset)
    if n <= 0:
        raise configuration.ConfigError(
            f"disag_offset {offset} leaves no training pair in a sequence of {length} steps; "
            f"use a disag_offset below batch_length"
        )
    inputs = feat[:, :n]
    if action is not None:
        inputs = torch.cat([inputs, action[:, 1 : n + 1]], -1)
    targets = target[:, offset : offset + n]
    firsts = torch.cumsum(is_first.float(), 1)
    mask = (firsts[:, offset : offset + n] - firsts[:, :n]) == 0
    return inputs, targets, mask.float()


# --------------------------------------------------------------------------- the ensemble


class Ensemble(nn.Module):
    """``models`` independent MLPs (``layers`` x Linear -> LayerNorm -> act, then a Linear to
    ``out_dim``), run as batched matmuls: weights ``[M, in, out]``, one ``einsum`` for the shared
    input layer and one ``baddbmm`` per further layer. ``[..., in]`` -> ``[M, ..., out]``.

    Initialised like :class:`networks.MLP` (DreamerV3's truncated normal for hidden layers, the
    uniform ``outscale`` 1 output), each member from its own draw.
    """

    def __init__(
        self, models: int, in_dim: int, out_dim: int, layers: int, units: int, act: str = "SiLU", norm: bool = True
    ):
        super().__init__()
        dims = [in_dim] + [units] * layers
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()  # hidden-layer biases, only without layer norm (as networks.MLP)
        self.norm_scale = nn.ParameterList()
        self.norm_shift = nn.ParameterList()
        for fan_in, fan_out in zip(dims[:-1], dims[1:]):
            std = math.sqrt(2.0 / (fan_in + fan_out)) / 0.87962566103423978
            weight = torch.empty(models, fan_in, fan_out)
            nn.init.trunc_normal_(weight, 0.0, std, -2.0 * std, 2.0 * std)
            self.weights.append(nn.Parameter(weight))
            if norm:
                self.norm_scale.append(nn.Parameter(torch.ones(models, 1, fan_out)))
                self.norm_shift.append(nn.Parameter(torch.zeros(models, 1, fan_out)))
            else:
                self.biases.append(nn.Parameter(torch.zeros(models, 1, fan_out)))
        limit = math.sqrt(3.0 * 2.0 / (dims[-1] + out_dim))
        self.out_weight = nn.Parameter(torch.empty(models, dims[-1], out_dim).uniform_(-limit, limit))
        self.out_bias = nn.Parameter(torch.zeros(models, 1, out_dim))
        self.act = networks.activation(act)()
        self.models, self.in_dim, self.out_dim, self._norm = models, in_dim, out_dim, norm

    def _linear(self, hidden: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        if hidden.dim() == 2:  # the shared input [N, in]: one matmul against every member's weights
            out = torch.einsum("ni,mio->mno", hidden, weight)
            return out if bias is None else out + bias
        if bias is None:
            return torch.bmm(hidden, weight)
        return torch.baddbmm(bias, hidden, weight)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        lead = inputs.shape[:-1]
        hidden = inputs.reshape(-1, self.in_dim)
        for i, weight in enumerate(self.weights):
            hidden = self._linear(hidden, weight, None if self._norm else self.biases[i])
            if self._norm:
                hidden = F.layer_norm(hidden, hidden.shape[-1:], eps=1e-3) * self.norm_scale[i] + self.norm_shift[i]
            hidden = self.act(hidden)
        out = self._linear(hidden, self.out_weight, self.out_bias)
        return out.reshape(self.models, *lead, self.out_dim)


# --------------------------------------------------------------------------- Plan2Explore


class NoveltyEnsemble(nn.Module):
    """Plan2Explore's ensemble alone: trained on the replay, read as a disagreement (novelty).

    ``update`` takes one optimiser step of the ensemble on the replayed posteriors (inputs
    detached from the world model); :meth:`novelty` is its disagreement at a state (and the
    action taken there, with ``disag_action_cond``). The planner scores candidates with it
    (``plan_entropy_source: disagreement``, ``plan_novelty_weight``) when no Plan2Explore
    explorer already trains one; :class:`Plan2Explore` extends it with its own actor-critic.
    """

    def __init__(self, world_model: models.WorldModel, action_dim: int, config):
        super().__init__()
        rssm = world_model.rssm
        # disag_models >= 2 (the reward is their std), disag_layers >= 0 and disag_units >= 1 are
        # checked with every key's range at config load (configuration.RANGES); this one spans two keys.
        if not 0 <= config.disag_offset < config.batch_length:
            raise configuration.ConfigError(
                f"disag_offset must be in [0, batch_length) = [0, {config.batch_length}), got {config.disag_offset}"
            )
        self.target = config.disag_target
        self.target_dim = target_size(config.disag_target, rssm, world_model.encoder.out_dim)
        self.action_cond = bool(config.disag_action_cond)
        in_dim = rssm.feat_dim + (action_dim if self.action_cond else 0)
        self.ensemble = Ensemble(
            config.disag_models,
            in_dim,
            self.target_dim,
            config.disag_layers,
            config.disag_units,
            config.act,
            config.norm,
        )
        # The world model's optimiser settings, as dreamerv3-torch: model_lr, opt_eps, weight_decay, grad_clip.
        self.optimizer = torch.optim.AdamW(
            self.ensemble.parameters(), lr=config.model_lr, eps=config.opt_eps, weight_decay=config.weight_decay
        )
        self._grad_clip = config.grad_clip
        self._log, self._offset = bool(config.disag_log), int(config.disag_offset)

    def novelty(self, feats: torch.Tensor, actions: torch.Tensor | None) -> torch.Tensor:
        """``feats [..., F]``, ``actions [..., A]`` (the action taken at each state; ignored
        without ``disag_action_cond``) -> ``[..., 1]``: :func:`disagreement` of the ensemble's
        predictions (its log with ``disag_log``)."""
        inputs = torch.cat([feats, actions], -1) if self.action_cond else feats
        return disagreement(self.ensemble(inputs), self._log)

    def targets(
        self, world_model: models.WorldModel, post: Mapping[str, torch.Tensor], data: Mapping[str, torch.Tensor]
    ) -> torch.Tensor:
        """The ``disag_target`` of every replayed step ``[B, T, D]``, detached."""
        with torch.no_grad():
            if self.target == "stoch":
                stoch = post["stoch"]
                return stoch.reshape(*stoch.shape[:2], -1)
            if self.target == "deter":
                return post["deter"]
            if self.target == "feat":
                return world_model.rssm.get_feat(post)
            # The world model does not hand its embedding out; re-encode (the updated encoder).
            return world_model.encoder(data)

    def ensemble_loss(
        self, feat: torch.Tensor, target: torch.Tensor, action: torch.Tensor | None, is_first: torch.Tensor
    ) -> torch.Tensor:
        """Unit-variance Gaussian NLL (without its constant) of the ``disag_offset``-ahead target,
        summed over target dimensions, averaged over members and valid pairs."""
        inputs, targets, mask = training_pairs(
            feat.detach(), target.detach(), action.detach() if action is not None else None, is_first, self._offset
        )
        preds = self.ensemble(inputs).float()  # [M, B, n, D]
        nll = 0.5 * (preds - targets.float().unsqueeze(0)).square().sum(-1)  # [M, B, n]
        return (nll * mask).sum() / (mask.sum().clamp_min(1.0) * preds.shape[0])

    def train_ensemble(
        self,
        world_model: models.WorldModel,
        post: Mapping[str, torch.Tensor],
        data: Mapping[str, torch.Tensor],
        amp=contextlib.nullcontext,
    ) -> dict[str, torch.Tensor]:
        """One ensemble step on the batch's detached posteriors ``[B, T]`` -> ``ensemble_loss``,
        ``ensemble_grad_norm``."""
        post = {k: v.detach() for k, v in post.items()}
        feat = world_model.rssm.get_feat(post)
        target = self.targets(world_model, post, data)
        with amp():
            loss = self.ensemble_loss(feat, target, data["action"] if self.action_cond else None, data["is_first"])
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        return {
            "ensemble_loss": loss.detach(),
            "ensemble_grad_norm": models.clip_and_step(self.optimizer, self.ensemble.parameters(), self._grad_clip),
        }

    def update(
        self,
        world_model: models.WorldModel,
        post: Mapping[str, torch.Tensor],
        data: Mapping[str, torch.Tensor],
        loss_fn=None,
        amp=contextlib.nullcontext,
    ) -> dict[str, torch.Tensor]:
        """One ensemble step -> metrics, ``novelty_`` prefixed (``loss_fn`` is unused)."""
        return {f"novelty_{k}": v for k, v in self.train_ensemble(world_model, post, data, amp).items()}


class Plan2Explore(NoveltyEnsemble):
    """Ensemble disagreement as intrinsic reward, with an actor-critic of its own.

    ``update`` trains the ensemble on the replayed posteriors (inputs detached from the world
    model), then the exploration actor-critic in imagination on :meth:`reward`. ``act`` samples
    the exploration actor. The task actor-critic is trained by the agent as usual.
    """

    def __init__(self, world_model: models.WorldModel, action_dim: int, config):
        super().__init__(world_model, action_dim, config)  # the ensemble and its optimiser
        self.behavior = models.ImagBehavior(world_model.rssm.feat_dim, action_dim, config)
        self._intr_scale, self._extr_scale = float(config.expl_intr_scale), float(config.expl_extr_scale)
        # A plain callable, not a registered module: the reward head stays the world model's (and
        # out of this module's state_dict).
        reward_head = world_model.heads["reward"]
        self._extrinsic: Callable[[torch.Tensor], torch.Tensor] = lambda feat: reward_head(feat).mode()
        self._intr_stats: tuple[torch.Tensor, torch.Tensor] | None = None

    def act(self, feat: torch.Tensor) -> torch.Tensor:
        return self.behavior.actor(feat).sample()

    def reward(self, feats: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``feats [H, N, F]``, ``actions [H, N, A]`` (the action taken at each state) -> ``[H, N, 1]``:
        ``expl_intr_scale * disagreement + expl_extr_scale * predicted extrinsic reward``."""
        intrinsic = self._intr_scale * self.novelty(feats, actions)
        self._intr_stats = (intrinsic.mean().detach(), intrinsic.std().detach())
        if self._extr_scale:
            return intrinsic + self._extr_scale * self._extrinsic(feats)
        return intrinsic

    def update(
        self,
        world_model: models.WorldModel,
        post: Mapping[str, torch.Tensor],
        data: Mapping[str, torch.Tensor],
        loss_fn=None,
        amp=contextlib.nullcontext,
    ) -> dict[str, torch.Tensor]:
        """One ensemble step, then one exploration actor-critic step -> metrics (``expl_`` prefixed).

        ``post``: the world model's posteriors of the batch ``[B, T]`` (detached); ``data`` the
        preprocessed batch; ``loss_fn`` the (possibly compiled) ``self.behavior.loss``.
        """
        post = {k: v.detach() for k, v in post.items()}
        metrics = self.train_ensemble(world_model, post, data, amp)
        with models.frozen(self.ensemble):  # the actor's gradient reaches the features, not the ensemble
            metrics.update(self.behavior.train_step(world_model, post, loss_fn, amp, reward_fn=self.reward))
        mean, std = self._intr_stats
        metrics.update(intr_reward_mean=mean, intr_reward_std=std)
        return {f"expl_{k}": v for k, v in metrics.items()}


BEHAVIORS = ("greedy", "random", "plan2explore")


def make(config, action_space: spaces.Box, world_model: models.WorldModel, behavior: models.ImagBehavior):
    """The ``expl_behavior`` of ``config``."""
    name = config.expl_behavior
    if name == "greedy":
        return Greedy(behavior)
    if name == "random":
        return Random(action_space)
    if name == "plan2explore":
        return Plan2Explore(world_model, int(action_space.shape[0]), config)
    raise configuration.ConfigError(f"expl_behavior must be one of {', '.join(BEHAVIORS)}, got '{name}'")
