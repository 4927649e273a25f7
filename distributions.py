"""Distributions with one interface, and the pure math behind them.

Every distribution here has the same five methods, all methods (never attributes):
``sample()``, ``mode()``, ``mean()``, ``log_prob(x)``, ``entropy()``. ``log_prob`` and
``entropy`` sum over the event dimensions and return the batch shape.
"""

from __future__ import annotations

import functools
import math

import torch
import torch.nn.functional as F


# --------------------------------------------------------------------------- pure math


def symlog(x: torch.Tensor) -> torch.Tensor:
    """sign(x) * ln(|x| + 1): compresses large magnitudes, identity-like near 0."""
    return torch.sign(x) * torch.log1p(torch.abs(x))


def symexp(x: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`symlog`: sign(x) * (exp(|x|) - 1)."""
    return torch.sign(x) * torch.expm1(torch.abs(x))


def twohot_neighbours(x: torch.Tensor, bins: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The two bins around ``x [...]`` (sorted ``bins [K]``) -> ``(below, above, weight_above)``,
    each ``[...]``: indices with ``above = below + 1`` and the share of the weight on ``above``
    (values outside the range are clipped to the end bins)."""
    num_bins = bins.shape[0]
    x = x.clamp(bins[0], bins[-1])
    above = torch.searchsorted(bins, x.contiguous(), right=True).clamp(1, num_bins - 1)
    below = above - 1
    low, high = bins[below], bins[above]
    return below, above, ((x - low) / (high - low)).clamp(0.0, 1.0)


def twohot_encode(x: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """Two-hot encoding of ``x [...]`` over sorted ``bins [K]`` -> ``[..., K]``.

    The weight is split between the two neighbouring bins in proportion to closeness, so
    ``(twohot_encode(x, bins) * bins).sum(-1) == x`` for x inside the bin range; values outside
    are clipped to the end bins.
    """
    below, above, weight_high = twohot_neighbours(x, bins)
    target = torch.zeros(*x.shape, bins.shape[0], dtype=x.dtype, device=x.device)
    target.scatter_(-1, below.unsqueeze(-1), (1.0 - weight_high).unsqueeze(-1))
    target.scatter_add_(-1, above.unsqueeze(-1), weight_high.unsqueeze(-1))
    return target


def twohot_decode(probs: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """Expected bin value ``sum_k probs[..., k] * bins[k]`` -> ``[...]``."""
    return (probs * bins).sum(-1)


def unimix_probs(logits: torch.Tensor, unimix: float) -> torch.Tensor:
    """Softmax probabilities mixed with ``unimix`` of the uniform distribution (DreamerV3's 1%)."""
    probs = torch.softmax(logits, -1)
    if unimix > 0.0:
        probs = (1.0 - unimix) * probs + unimix / probs.shape[-1]
    return probs


def categorical_entropy(probs: torch.Tensor) -> torch.Tensor:
    """Shannon entropy (nats) over the last axis: ``-sum p ln p`` -> ``[...]``."""
    return -(probs * torch.log(probs.clamp_min(1e-12))).sum(-1)


def categorical_kl(probs_p: torch.Tensor, probs_q: torch.Tensor) -> torch.Tensor:
    """KL(p || q) over the last axis -> ``[...]``."""
    log_p = torch.log(probs_p.clamp_min(1e-12))
    log_q = torch.log(probs_q.clamp_min(1e-12))
    return (probs_p * (log_p - log_q)).sum(-1)


# --------------------------------------------------------------------------- distributions


class OneHotCategorical:
    """Independent categoricals over the last axis, with 1% unimix and straight-through samples.

    ``logits [..., K]``; ``event_dims`` further trailing axes (before K) are summed in
    ``log_prob``/``entropy`` (the RSSM's 32 latents use ``event_dims=1``).
    """

    def __init__(self, logits: torch.Tensor, unimix: float = 0.0, event_dims: int = 0):
        logits = logits.float()
        self.probs = unimix_probs(logits, unimix)
        # Normalised log-probabilities. Without unimix a saturated logit underflows a probability
        # to 0; log_softmax keeps its log finite, so log_prob never computes 0 * log(0) = NaN.
        self.logits = torch.log(self.probs) if unimix > 0.0 else torch.log_softmax(logits, -1)
        self._event_dims = event_dims

    def _sum_events(self, x: torch.Tensor) -> torch.Tensor:
        return x.sum(tuple(range(-self._event_dims, 0))) if self._event_dims else x

    def mode(self) -> torch.Tensor:
        index = self.probs.argmax(-1)
        onehot = F.one_hot(index, self.probs.shape[-1]).to(self.probs.dtype)
        return onehot + self.probs - self.probs.detach()

    def sample_with_score_point(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(sample, sample)``: a one-hot sample is also where its ``log_prob`` is taken."""
        sample = self.sample()
        return sample, sample

    def sample(self) -> torch.Tensor:
        # Inverse CDF: one uniform per categorical and a compare against the cumulative
        # probabilities (no logarithms; torch.multinomial samples row by row).
        cdf = self.probs.detach().cumsum(-1)
        uniform = torch.rand_like(cdf[..., :1]) * cdf[..., -1:]
        index = (uniform >= cdf).sum(-1).clamp_(max=self.probs.shape[-1] - 1)
        onehot = F.one_hot(index, self.probs.shape[-1]).to(self.probs.dtype)
        return onehot + self.probs - self.probs.detach()

    def mean(self) -> torch.Tensor:
        return self.probs

    def log_prob(self, onehot: torch.Tensor) -> torch.Tensor:
        return self._sum_events((onehot * self.logits).sum(-1))

    def entropy(self) -> torch.Tensor:
        return self._sum_events(categorical_entropy(self.probs))

    def kl(self, other: "OneHotCategorical") -> torch.Tensor:
        return self._sum_events(categorical_kl(self.probs, other.probs))


class GaussianLatent:
    """Diagonal Gaussian over ``[..., S]`` (the RSSM's continuous latents); event axis last."""

    def __init__(self, mean: torch.Tensor, std: torch.Tensor):
        self.loc, self.std = mean.float(), std.float()

    def sample(self) -> torch.Tensor:
        return self.loc + self.std * torch.randn_like(self.loc)

    def mode(self) -> torch.Tensor:
        return self.loc

    def mean(self) -> torch.Tensor:
        return self.loc

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        z = (x - self.loc) / self.std
        return (-0.5 * z**2 - torch.log(self.std) - 0.5 * math.log(2 * math.pi)).sum(-1)

    def entropy(self) -> torch.Tensor:
        """Differential entropy, summed over the latent dimensions."""
        return (0.5 + 0.5 * math.log(2 * math.pi) + torch.log(self.std)).sum(-1)

    def kl(self, other: "GaussianLatent") -> torch.Tensor:
        var_ratio = (self.std / other.std) ** 2
        t1 = ((self.loc - other.loc) / other.std) ** 2
        return (0.5 * (var_ratio + t1 - 1.0 - torch.log(var_ratio))).sum(-1)


class BoundedNormal(GaussianLatent):
    """Diagonal Gaussian actor head for actions in [-1, 1] (dreamerv3-torch's ``normal``).

    mean = tanh(raw_mean); std = (max_std - min_std) * sigmoid(raw_std + 2) + min_std. A sample x
    outside [-1, 1] is rescaled by the detached factor 1 / |x| (dreamerv3-torch's ``absmax``): its
    value is sign(x), its gradient the reparameterised one scaled by 1 / |x|.
    ``[..., A]``; event axis is the last one.

    A score-function (REINFORCE) gradient must take ``log_prob`` at the unbounded sample
    (:meth:`sample_with_score_point`): at the bounded one, every sample past a bound has the
    log-density of the bound, so E[grad log p] is no longer 0 and any offset of the advantage
    pushes the std to its maximum and the mean to a bound (results/cpu/sizing.md, row s6).
    """

    def __init__(self, raw_mean: torch.Tensor, raw_std: torch.Tensor, min_std: float, max_std: float):
        super().__init__(
            torch.tanh(raw_mean.float()), (max_std - min_std) * torch.sigmoid(raw_std.float() + 2.0) + min_std
        )

    @staticmethod
    def bound(x: torch.Tensor) -> torch.Tensor:
        return x * (1.0 / x.abs().clamp(min=1.0)).detach()

    def sample(self) -> torch.Tensor:
        return self.bound(super().sample())

    def sample_with_score_point(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(action, x)``: the bounded action and the unbounded sample x it came from, where
        ``log_prob`` is the density of what was drawn (the same random numbers as :meth:`sample`)."""
        x = super().sample()
        return self.bound(x), x


class SymlogTwoHot:
    """Categorical over symlog-spaced bins (reward, critic and entropy heads). ``logits [..., 1, K]``.

    The predicted scalar is symexp of the expected bin; ``log_prob(x)`` is the two-hot
    cross-entropy of symlog(x). Output shape ``[..., 1]`` for ``mode``/``mean``, ``[...]`` for
    ``log_prob``.
    """

    def __init__(self, logits: torch.Tensor, bins: torch.Tensor):
        self.logits = logits.float()
        self.bins = bins

    @functools.cached_property
    def probs(self) -> torch.Tensor:
        # On first use: a critic trained by log_prob alone never needs its [..., K] softmax.
        return torch.softmax(self.logits, -1)

    def mean(self) -> torch.Tensor:
        return symexp(twohot_decode(self.probs, self.bins))

    def mode(self) -> torch.Tensor:
        return self.mean()

    def sample(self) -> torch.Tensor:
        return self.mean()

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        # The two-hot cross-entropy from its two nonzero terms: the same sum as against
        # twohot_encode's dense [..., K] target, without building or multiplying it.
        # (gather does not broadcast: both are first expanded to the common batch shape)
        shape = torch.broadcast_shapes(x.shape, self.logits.shape[:-1])
        below, above, weight_high = twohot_neighbours(symlog(x.float()).expand(shape), self.bins)
        log_probs = torch.log_softmax(self.logits, -1).expand(*shape, self.bins.shape[0])
        at = lambda index: log_probs.gather(-1, index.unsqueeze(-1)).squeeze(-1)
        return ((1.0 - weight_high) * at(below) + weight_high * at(above)).sum(-1)

    def entropy(self) -> torch.Tensor:
        return categorical_entropy(self.probs).sum(-1)


class Bernoulli:
    """Bernoulli from logits (continue head; the decoder's ``binary`` vectors). ``logits [..., *event]``;
    ``log_prob`` and ``entropy`` sum the ``event_dims`` trailing axes (the continue head's ``[..., 1]``: 1)."""

    def __init__(self, logits: torch.Tensor, event_dims: int = 1):
        self.logits = logits.float()
        self._dims = tuple(range(-event_dims, 0))

    def mean(self) -> torch.Tensor:
        return torch.sigmoid(self.logits)

    def mode(self) -> torch.Tensor:
        return (self.logits > 0).float()

    def sample(self) -> torch.Tensor:
        return torch.bernoulli(self.mean())

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        return -F.binary_cross_entropy_with_logits(self.logits, x.float(), reduction="none").sum(self._dims)

    def entropy(self) -> torch.Tensor:
        p = self.mean()
        return -(p * F.logsigmoid(self.logits) + (1 - p) * F.logsigmoid(-self.logits)).sum(self._dims)


class MSE:
    """Deterministic prediction scored by negative squared error (image decoder).

    ``pred [..., *event]``; ``event_dims`` trailing axes are summed. With ``symlog=True`` the
    prediction lives in symlog space: targets are symlogged and ``mode()`` returns symexp(pred).
    """

    def __init__(self, pred: torch.Tensor, event_dims: int, symlog: bool = False):
        self.pred = pred.float()
        self._dims = tuple(range(-event_dims, 0))
        self._symlog = symlog

    def mode(self) -> torch.Tensor:
        return symexp(self.pred) if self._symlog else self.pred

    def mean(self) -> torch.Tensor:
        return self.mode()

    def sample(self) -> torch.Tensor:
        return self.mode()

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        target = symlog(x.float()) if self._symlog else x.float()
        # mse_loss: the same squared errors as (pred - target) ** 2 in one fused pass forward and
        # one backward (the pow took two more over every pixel: half of an image loss's time)
        pred, target = torch.broadcast_tensors(self.pred, target)
        return -F.mse_loss(pred, target, reduction="none").sum(self._dims)

    def entropy(self) -> torch.Tensor:
        return torch.zeros(self.pred.shape[: self.pred.dim() - len(self._dims)], device=self.pred.device)
