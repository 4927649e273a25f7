"""Building blocks: MLPs, the conv encoder/decoder, the multi-key encoder/decoder and the RSSM.

Shapes: networks take ``[..., features]`` (any leading axes) unless stated; images are
``[..., H, W, C]`` floats in [0, 1] at the model boundary and NCHW inside the conv stacks.
"""

from __future__ import annotations

import math
import re
from typing import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import nn

import distributions as D

State = dict[str, torch.Tensor]


# --------------------------------------------------------------------------- initialisation


def _fan_avg(weight: torch.Tensor) -> float:
    receptive = weight[0, 0].numel() if weight.dim() > 2 else 1
    return (weight.shape[0] + weight.shape[1]) * receptive / 2.0


def init_hidden_(module: nn.Module) -> None:
    """Truncated normal, variance 1/fan_avg (DreamerV3's hidden-layer initialiser)."""
    if isinstance(module, (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)):
        std = math.sqrt(1.0 / _fan_avg(module.weight)) / 0.87962566103423978
        nn.init.trunc_normal_(module.weight, 0.0, std, -2.0 * std, 2.0 * std)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)


def init_split_linear_(parts: Sequence[nn.Linear]) -> None:
    """Initialise Linears that together act as one layer on ``cat(inputs)`` (summed outputs) the
    way :func:`init_hidden_` initialises that fused layer: one weight, fan-in the sum of theirs."""
    fused = nn.Linear(sum(p.in_features for p in parts), parts[0].out_features, bias=False)
    init_hidden_(fused)
    with torch.no_grad():
        for part, weight in zip(parts, fused.weight.split([p.in_features for p in parts], 1)):
            part.weight.copy_(weight)
            if part.bias is not None:
                part.bias.zero_()


def init_output_(module: nn.Module, scale: float) -> None:
    """Uniform with variance ``scale``/fan_avg; ``scale`` 0 gives zero outputs (critic start)."""
    limit = math.sqrt(3.0 * scale / _fan_avg(module.weight))
    nn.init.uniform_(module.weight, -limit, limit)
    if module.bias is not None:
        nn.init.zeros_(module.bias)


def activation(name: str) -> type[nn.Module]:
    if not hasattr(nn, name):
        raise ValueError(f"unknown activation '{name}'; use a torch.nn name such as SiLU, ELU, Tanh")
    return getattr(nn, name)


# --------------------------------------------------------------------------- MLP


class MLP(nn.Module):
    """``layers`` x (Linear -> LayerNorm -> act), then a Linear to ``out_dim`` (if given)."""

    def __init__(
        self,
        in_dim: int,
        out_dim: int | None,
        layers: int,
        units: int,
        act="SiLU",
        norm=True,
        outscale=1.0,
        symlog_inputs=False,
    ):
        super().__init__()
        blocks: list[nn.Module] = []
        dim = in_dim
        for _ in range(layers):
            blocks.append(nn.Linear(dim, units, bias=not norm))
            if norm:
                blocks.append(nn.LayerNorm(units, eps=1e-3))
            blocks.append(activation(act)())
            dim = units
        self.hidden = nn.Sequential(*blocks)
        self.hidden.apply(init_hidden_)
        self.out = nn.Linear(dim, out_dim) if out_dim is not None else None
        if self.out is not None:
            init_output_(self.out, outscale)
        self.out_dim = out_dim if out_dim is not None else dim
        self._symlog_inputs = symlog_inputs

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self._symlog_inputs:
            x = D.symlog(x)
        x = self.hidden(x)
        return self.out(x) if self.out is not None else x


class TwoHotHead(nn.Module):
    """MLP -> :class:`distributions.SymlogTwoHot` over 255 bins in symlog space [-20, 20]."""

    def __init__(self, in_dim: int, layers: int, units: int, act: str, norm: bool, outscale: float, bins=255):
        super().__init__()
        self.mlp = MLP(in_dim, bins, layers, units, act, norm, outscale)
        self.register_buffer("bins", torch.linspace(-20.0, 20.0, bins), persistent=False)

    def forward(self, feat: torch.Tensor) -> D.SymlogTwoHot:
        return D.SymlogTwoHot(self.mlp(feat).unsqueeze(-2), self.bins)


class BernoulliHead(nn.Module):
    def __init__(self, in_dim: int, layers: int, units: int, act: str, norm: bool, outscale: float):
        super().__init__()
        self.mlp = MLP(in_dim, 1, layers, units, act, norm, outscale)

    def forward(self, feat: torch.Tensor) -> D.Bernoulli:
        return D.Bernoulli(self.mlp(feat))


class ActorHead(nn.Module):
    """Policy head: ``normal`` (bounded Gaussian, continuous) or ``onehot`` (discrete, unimix)."""

    def __init__(
        self,
        in_dim: int,
        action_dim: int,
        layers: int,
        units: int,
        act: str,
        norm: bool,
        dist: str,
        min_std: float,
        max_std: float,
        unimix_ratio: float,
        outscale: float,
    ):
        super().__init__()
        if dist not in ("normal", "onehot"):
            raise ValueError(f"actor.dist must be normal or onehot, got '{dist}'")
        self._dist = dist
        self.continuous = dist == "normal"
        out = 2 * action_dim if dist == "normal" else action_dim
        self.mlp = MLP(in_dim, out, layers, units, act, norm, outscale)
        self._min_std, self._max_std, self._unimix = min_std, max_std, unimix_ratio

    def forward(self, feat: torch.Tensor):
        out = self.mlp(feat)
        if self._dist == "normal":
            raw_mean, raw_std = out.chunk(2, -1)
            return D.BoundedNormal(raw_mean, raw_std, self._min_std, self._max_std)
        return D.OneHotCategorical(out, self._unimix)


# --------------------------------------------------------------------------- convolutional stacks


class ChannelNorm(nn.Module):
    """LayerNorm over channels at every pixel of an NCHW map."""

    def __init__(self, channels: int):
        super().__init__()
        self.norm = nn.LayerNorm(channels, eps=1e-3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


class ConvEncoder(nn.Module):
    """Stride-2 convs (kernel 4) halving the image down to ``minres``; depth doubles per stage.

    ``[..., H, W, C]`` floats in [0, 1] -> ``[..., out_dim]``.
    """

    def __init__(self, in_shape: Sequence[int], depth: int, act: str, norm: bool, kernel_size: int, minres: int):
        super().__init__()
        height, _, channels = in_shape
        stages = int(round(math.log2(height / minres)))
        layers: list[nn.Module] = []
        in_ch, out_ch = channels, depth
        for _ in range(stages):
            layers.append(nn.Conv2d(in_ch, out_ch, kernel_size, 2, padding=(kernel_size - 2) // 2, bias=not norm))
            if norm:
                layers.append(ChannelNorm(out_ch))
            layers.append(activation(act)())
            in_ch, out_ch = out_ch, out_ch * 2
        self.layers = nn.Sequential(*layers)
        self.layers.apply(init_hidden_)
        self.out_dim = in_ch * minres * minres

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        lead = image.shape[:-3]
        x = image.reshape(-1, *image.shape[-3:]).permute(0, 3, 1, 2) - 0.5
        return self.layers(x).reshape(*lead, self.out_dim)


class ConvDecoder(nn.Module):
    """Linear to a ``minres`` map, then stride-2 transposed convs up to the image.

    ``[..., feat]`` -> mean image ``[..., H, W, C]`` (centred on 0.5).
    """

    def __init__(
        self,
        feat_dim: int,
        out_shape: Sequence[int],
        depth: int,
        act: str,
        norm: bool,
        kernel_size: int,
        minres: int,
        sigmoid: bool,
        outscale: float,
    ):
        super().__init__()
        height, width, channels = out_shape
        stages = int(round(math.log2(height / minres)))
        self._minres, self._out_shape, self._sigmoid = minres, tuple(out_shape), sigmoid
        self._top_ch = depth * 2 ** (stages - 1)
        self.linear = nn.Linear(feat_dim, minres * minres * self._top_ch)
        init_output_(self.linear, 1.0)
        layers: list[nn.Module] = []
        in_ch = self._top_ch
        for i in range(stages):
            last = i == stages - 1
            out_ch = channels if last else in_ch // 2
            conv = nn.ConvTranspose2d(
                in_ch, out_ch, kernel_size, 2, padding=(kernel_size - 2) // 2, bias=last or not norm
            )
            if last:
                init_output_(conv, outscale)
            else:
                init_hidden_(conv)
            layers.append(conv)
            if not last:
                if norm:
                    layers.append(ChannelNorm(out_ch))
                layers.append(activation(act)())
            in_ch = out_ch
        self.layers = nn.Sequential(*layers)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        lead = feat.shape[:-1]
        x = self.linear(feat.reshape(-1, feat.shape[-1]))
        x = x.reshape(-1, self._top_ch, self._minres, self._minres)
        x = self.layers(x).permute(0, 2, 3, 1)
        x = torch.sigmoid(x) if self._sigmoid else x + 0.5
        return x.reshape(*lead, *self._out_shape)


def select_keys(shapes: Mapping[str, Sequence[int]], cnn_pattern: str, mlp_pattern: str):
    """Observation keys by regex: image keys (3 dims) for the CNN, vector keys (1 dim) for the MLP."""
    cnn = {k: tuple(v) for k, v in shapes.items() if len(v) == 3 and re.match(cnn_pattern, k)}
    mlp = {k: tuple(v) for k, v in shapes.items() if len(v) in (0, 1) and re.match(mlp_pattern, k)}
    return cnn, mlp


class MultiEncoder(nn.Module):
    """Encodes the obs dict: image keys stacked on channels through a CNN, vectors through an MLP."""

    def __init__(self, shapes: Mapping[str, Sequence[int]], cfg):
        super().__init__()
        self.cnn_shapes, self.mlp_shapes = select_keys(shapes, cfg.cnn_keys, cfg.mlp_keys)
        if not self.cnn_shapes and not self.mlp_shapes:
            raise ValueError(
                f"encoder selects no observation: cnn_keys '{cfg.cnn_keys}' and mlp_keys '{cfg.mlp_keys}' "
                f"match none of {sorted(shapes)}"
            )
        self.out_dim = 0
        if self.cnn_shapes:
            first = next(iter(self.cnn_shapes.values()))
            channels = sum(s[-1] for s in self.cnn_shapes.values())
            self.cnn = ConvEncoder(
                (*first[:2], channels), cfg.cnn_depth, cfg.act, cfg.norm, cfg.kernel_size, cfg.minres
            )
            self.out_dim += self.cnn.out_dim
        if self.mlp_shapes:
            in_dim = sum(max(1, math.prod(s)) for s in self.mlp_shapes.values())
            self.mlp = MLP(
                in_dim, None, cfg.mlp_layers, cfg.mlp_units, cfg.act, cfg.norm, symlog_inputs=cfg.symlog_inputs
            )
            self.out_dim += self.mlp.out_dim

    def forward(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        outputs = []
        if self.cnn_shapes:
            outputs.append(self.cnn(torch.cat([obs[k] for k in self.cnn_shapes], -1)))
        if self.mlp_shapes:
            vectors = [obs[k].reshape(*obs[k].shape[: obs[k].dim() - len(s)], -1) for k, s in self.mlp_shapes.items()]
            outputs.append(self.mlp(torch.cat(vectors, -1)))
        return torch.cat(outputs, -1) if len(outputs) > 1 else outputs[0]


# symlog_mse: DreamerV3's squared error in symlog space. binary: a Bernoulli log-likelihood per entry, for
# vectors of 0s and 1s (one-hot cells): a 100-entry one-hot scored by symlog_mse loses at most ~0.5 by
# predicting its mean, less than the KL that encoding the cell costs, so the model never encodes it
# (results/deep_sea/README.md); its Bernoulli likelihood loses ~5.6 nats.
VECTOR_DISTS = ("symlog_mse", "binary")


class MultiDecoder(nn.Module):
    """Reconstructs the encoder's keys from the feature: a dict ``key -> distribution``."""

    def __init__(self, feat_dim: int, shapes: Mapping[str, Sequence[int]], cfg):
        super().__init__()
        self.cnn_shapes, self.mlp_shapes = select_keys(shapes, cfg.cnn_keys, cfg.mlp_keys)
        if cfg.image_dist != "mse" or cfg.vector_dist not in VECTOR_DISTS:
            raise ValueError(
                f"decoder.image_dist must be mse and decoder.vector_dist one of {', '.join(VECTOR_DISTS)}, "
                f"got {cfg.image_dist} and {cfg.vector_dist}"
            )
        self._vector_dist = cfg.vector_dist
        if self.cnn_shapes:
            first = next(iter(self.cnn_shapes.values()))
            channels = sum(s[-1] for s in self.cnn_shapes.values())
            self.cnn = ConvDecoder(
                feat_dim,
                (*first[:2], channels),
                cfg.cnn_depth,
                cfg.act,
                cfg.norm,
                cfg.kernel_size,
                cfg.minres,
                cfg.cnn_sigmoid,
                cfg.outscale,
            )
        if self.mlp_shapes:
            self._sizes = [max(1, math.prod(s)) for s in self.mlp_shapes.values()]
            self.mlp = MLP(feat_dim, sum(self._sizes), cfg.mlp_layers, cfg.mlp_units, cfg.act, cfg.norm, cfg.outscale)

    def forward(self, feat: torch.Tensor) -> dict[str, D.MSE | D.Bernoulli]:
        dists: dict[str, D.MSE | D.Bernoulli] = {}
        if self.cnn_shapes:
            image = self.cnn(feat)
            splits = [s[-1] for s in self.cnn_shapes.values()]
            for (key, _), part in zip(self.cnn_shapes.items(), image.split(splits, -1)):
                dists[key] = D.MSE(part, event_dims=3)
        if self.mlp_shapes:
            out = self.mlp(feat)
            for (key, shape), part in zip(self.mlp_shapes.items(), out.split(self._sizes, -1)):
                part = part.reshape(*feat.shape[:-1], *shape)
                if self._vector_dist == "binary":
                    dists[key] = D.Bernoulli(part, event_dims=len(shape))
                else:
                    dists[key] = D.MSE(part, event_dims=len(shape), symlog=True)
        return dists


# --------------------------------------------------------------------------- RSSM


class LayerNormGRUCell(nn.Module):
    """GRU cell with one fused Linear and LayerNorm over the gates (DreamerV3), update bias -1."""

    def __init__(self, in_dim: int, deter: int, norm: bool = True):
        super().__init__()
        self.linear = nn.Linear(in_dim + deter, 3 * deter, bias=not norm)
        self.norm = nn.LayerNorm(3 * deter, eps=1e-3) if norm else nn.Identity()
        init_hidden_(self.linear)

    def forward(self, x: torch.Tensor, deter: torch.Tensor) -> torch.Tensor:
        parts = self.norm(self.linear(torch.cat([x, deter], -1)))
        reset, candidate, update = parts.chunk(3, -1)
        reset = torch.sigmoid(reset)
        candidate = torch.tanh(reset * candidate)
        update = torch.sigmoid(update - 1.0)
        return update * candidate + (1.0 - update) * deter


class RSSM(nn.Module):
    """Recurrent state-space model: h_t = f(h_{t-1}, z_{t-1}, a_{t-1}); prior p(z|h); posterior q(z|h, x).

    A state is a dict of ``[B, ...]`` tensors: ``deter [B, D]``, ``stoch [B, S, K]`` and ``logits
    [B, S, K]`` for discrete latents (``discrete`` = K > 0), or ``stoch/mean/std [B, S]`` for
    Gaussian latents. ``get_feat(state) -> [B, S*K + D]``; ``get_dist(state).entropy()`` is
    H(p(z|h)) for a prior state (the sum of the S categorical entropies, with unimix).

    The planner uses exactly ``initial``, ``obs_step``, ``img_step``, ``get_feat`` and ``get_dist``.
    """

    def __init__(
        self,
        stoch: int,
        deter: int,
        hidden: int,
        discrete: int,
        action_dim: int,
        embed_dim: int,
        rec_depth: int = 1,
        act: str = "SiLU",
        norm: bool = True,
        unimix: float = 0.01,
        initial: str = "learned",
        mean_act: str = "none",
        std_act: str = "sigmoid2",
        min_std: float = 0.1,
    ):
        super().__init__()
        if initial not in ("learned", "zeros"):
            raise ValueError(f"initial must be learned or zeros, got '{initial}'")
        self.stoch, self.deter, self.discrete = stoch, deter, discrete
        self.rec_depth, self.unimix = rec_depth, unimix
        self._initial, self._mean_act, self._std_act, self._min_std = initial, mean_act, std_act, min_std
        self.stoch_flat = stoch * discrete if discrete else stoch
        self.feat_dim = self.stoch_flat + deter
        stat_dim = self.stoch_flat if discrete else 2 * stoch

        def dense(in_dim):
            layers = [nn.Linear(in_dim, hidden, bias=not norm)]
            layers += [nn.LayerNorm(hidden, eps=1e-3)] if norm else []
            module = nn.Sequential(*layers, activation(act)())
            module.apply(init_hidden_)
            return module

        self.img_in = dense(self.stoch_flat + action_dim)
        self.cell = LayerNormGRUCell(hidden, deter, norm)
        self.img_out = dense(deter)
        # The posterior's input layer acts on cat(deter, embed); it is split in two Linears so
        # that the embedding half is applied to the whole sequence at once, outside the scan.
        # Both halves are cut from one fused layer's initialisation (fan-in deter + embed), as
        # in dreamerv3-torch: initialised separately, the deter half started with ~3x the
        # reference's std (0.044 vs 0.015 at dmc_vision sizes) and outweighed the observation.
        self.obs_deter = nn.Linear(deter, hidden, bias=False)
        self.obs_embed = nn.Linear(embed_dim, hidden, bias=not norm)
        self.obs_norm = nn.Sequential(nn.LayerNorm(hidden, eps=1e-3) if norm else nn.Identity(), activation(act)())
        init_split_linear_((self.obs_deter, self.obs_embed))
        self.img_stat = nn.Linear(hidden, stat_dim)
        self.obs_stat = nn.Linear(hidden, stat_dim)
        init_output_(self.img_stat, 1.0)
        init_output_(self.obs_stat, 1.0)
        self.init_deter = nn.Parameter(torch.zeros(1, deter), requires_grad=initial == "learned")

    # ------------------------------------------------------------------ statistics and states

    def _stats(self, raw: torch.Tensor) -> State:
        if self.discrete:
            return {"logits": raw.reshape(*raw.shape[:-1], self.stoch, self.discrete)}
        mean, std = raw.chunk(2, -1)
        if self._mean_act == "tanh5":
            mean = 5.0 * torch.tanh(mean / 5.0)
        std = {
            "softplus": lambda s: F.softplus(s),
            "sigmoid": torch.sigmoid,
            "sigmoid2": lambda s: 2.0 * torch.sigmoid(s / 2.0),
        }[self._std_act](std) + self._min_std
        return {"mean": mean, "std": std}

    def get_dist(self, state: Mapping[str, torch.Tensor]):
        if self.discrete:
            return D.OneHotCategorical(state["logits"], self.unimix, event_dims=1)
        return D.GaussianLatent(state["mean"], state["std"])

    def get_feat(self, state: Mapping[str, torch.Tensor]) -> torch.Tensor:
        stoch = state["stoch"]
        return torch.cat(
            [stoch.reshape(*stoch.shape[: stoch.dim() - (2 if self.discrete else 1)], -1), state["deter"]], -1
        )

    def prior_stats(self, deter: torch.Tensor) -> State:
        """The prior's distribution parameters p(z | h) for ``deter [..., D]`` (no sample)."""
        return self._stats(self.img_stat(self.img_out(deter)))

    def _prior_from_deter(self, deter: torch.Tensor, sample: bool = True) -> State:
        state = self._stats(self.img_stat(self.img_out(deter)))
        dist = self.get_dist(state)
        state["stoch"] = dist.sample() if sample else dist.mode()
        state["deter"] = deter
        return state

    def initial(self, batch_size: int) -> State:
        """The state before the first observation: ``deter = tanh(W)`` and the prior's mode."""
        deter = torch.tanh(self.init_deter).expand(batch_size, -1)
        if self._initial == "zeros":
            deter = torch.zeros_like(deter)
        return self._prior_from_deter(deter, sample=False)

    # ------------------------------------------------------------------ steps

    def img_step(self, prev_state: Mapping[str, torch.Tensor], prev_action: torch.Tensor, sample: bool = True) -> State:
        """One prior step from ``prev_state [B]`` and ``prev_action [B, A]`` -> prior state ``[B]``."""
        return self._prior_from_deter(self._recurrent(prev_state, prev_action), sample)

    def _recurrent(self, prev_state: Mapping[str, torch.Tensor], prev_action: torch.Tensor) -> torch.Tensor:
        """h_t = f(h_{t-1}, z_{t-1}, a_{t-1}) -> ``deter [B, D]``."""
        x = self.img_in(torch.cat([prev_state["stoch"].flatten(1), prev_action], -1))
        deter = prev_state["deter"]
        for _ in range(self.rec_depth):
            deter = self.cell(x, deter)
        return deter

    def _reset(
        self, prev_state: Mapping[str, torch.Tensor], prev_action: torch.Tensor, is_first: torch.Tensor, init: State
    ):
        """Where ``is_first [B]`` is set, replace the state by ``init`` and zero the action."""
        first = is_first.bool()
        state = {}
        for key, value in prev_state.items():
            # one select per key (not value * keep + init * (1 - keep): four ops, the same values)
            state[key] = torch.where(first.reshape(-1, *([1] * (value.dim() - 1))), init[key], value)
        return state, prev_action * (~first).unsqueeze(-1).to(prev_action.dtype)

    def _posterior(self, deter: torch.Tensor, embed_proj: torch.Tensor, sample: bool = True) -> State:
        state = self._stats(self.obs_stat(self.obs_norm(self.obs_deter(deter) + embed_proj)))
        dist = self.get_dist(state)
        state["stoch"] = dist.sample() if sample else dist.mode()
        state["deter"] = deter
        return state

    def obs_step(
        self,
        prev_state: Mapping[str, torch.Tensor],
        prev_action: torch.Tensor,
        embed: torch.Tensor,
        is_first: torch.Tensor,
        sample: bool = True,
    ) -> tuple[State, State]:
        """Filter one observation: ``embed [B, E]`` -> ``(posterior, prior)`` states ``[B]``.

        The prior's ``stoch`` is its mode: only the posterior is sampled, so a step draws the same
        random numbers as the same step inside :meth:`observe`.
        """
        prev_state, prev_action = self._reset(prev_state, prev_action, is_first, self.initial(embed.shape[0]))
        deter = self._recurrent(prev_state, prev_action)
        post = self._posterior(deter, self.obs_embed(embed), sample)
        return post, self._prior_from_deter(deter, sample=False)

    def observe(
        self, embed: torch.Tensor, action: torch.Tensor, is_first: torch.Tensor, state: State | None = None
    ) -> tuple[State, State]:
        """Filter sequences ``embed [B, T, E]``, ``action [B, T, A]`` (the action that led to each
        step), ``is_first [B, T]`` -> ``(posterior, prior)`` with ``[B, T, ...]`` tensors.

        Without ``state`` the first step of every sequence is treated as ``is_first``: it starts
        from :meth:`initial` and its action is zeroed. With ``state`` (the posterior before step 0)
        the sequence continues from it.

        Only the recurrence runs step by step; the embedding projection and the prior's output
        layers run on the whole sequence at once.
        """
        batch, length = embed.shape[:2]
        embed_proj = self.obs_embed(embed)
        init = self.initial(batch)
        if state is None:
            # A window without a given state starts as an episode does: from the initial state
            # with a zero action (dreamerv3-torch marks every sampled window's first step
            # is_first). Replay windows mostly start mid-episode; feeding the initial state
            # with the real previous action would train on inputs that never occur when acting.
            state = init
            is_first = is_first.clone()
            is_first[:, 0] = 1.0
        posts: list[State] = []
        for t in range(length):
            prev, prev_action = self._reset(state, action[:, t], is_first[:, t], init)
            state = self._posterior(self._recurrent(prev, prev_action), embed_proj[:, t])
            posts.append(state)
        # One stack per key at the end (autograd needs the per-step tensors; no per-step cat).
        post = {k: torch.stack([p[k] for p in posts], 1) for k in posts[0]}
        prior = self._stats(self.img_stat(self.img_out(post["deter"])))
        prior["deter"] = post["deter"]
        return post, prior

    def kl_terms(self, post: State, prior: State) -> tuple[torch.Tensor, torch.Tensor]:
        """``(rep, dyn)``, both ``[B, T]``: rep = KL(q || sg(p)) reaches the encoder only, dyn =
        KL(sg(q) || p) reaches the prior only. Equal in value; different in gradient."""
        detach = lambda s: {k: v.detach() for k, v in s.items()}
        rep = self.get_dist(post).kl(self.get_dist(detach(prior)))
        dyn = self.get_dist(detach(post)).kl(self.get_dist(prior))
        return rep, dyn
