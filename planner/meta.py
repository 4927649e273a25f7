"""The meta-head: a light PPO policy that decides, every env step, whether to replan.

Pieces (ground floor: torch, numpy and :mod:`planner.ppo` only):

* :func:`meta_observation` - the PPO observation (paper, Method): concat of the encoder
  embedding, the posterior feature, step / time_limit, the actor's greedy action, the position
  within the current plan / plan length, the in-plan flag and the current plan's final feature.
* :class:`MetaHead` - separate actor (categorical over ``meta_action_quant`` values
  p in {0, 1/(Q-1), ..., 1}) and critic MLPs, He-initialised, output bias toward the
  intermediate p values, and their Adams.
* :func:`replan_probability` / :func:`replan_draw` - the p -> p^2 squash and the u < p^2 test.
* :func:`meta_rewards` - the sequence-level meta reward (pure, on a whole array).
* :class:`MetaBuffer` - the FIFO of meta-transitions, with meta rewards computed as soon as the
  steps they need exist.

Shapes: observations ``[B, D]``; buffer columns are indexed by transition.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

from . import ppo

# Logit bias added at initialisation to the interior values p in (0, 1); the end values 0 and 1
# get 0. With Q = 5 that starts the policy at about 0.27 for each of p = .25, .5, .75 and 0.10 for
# p = 0 and p = 1 (the paper: "bias the PPO head's initial logits toward intermediate p values").
INTERMEDIATE_BIAS = 1.0
# The policy's output weights are He-initialised and then scaled by this gain, so that the bias,
# not the random input projection, sets the initial preferences.
POLICY_OUT_GAIN = 0.01

# Meta-reward presets (paper, meta-reward ablation): (rew_multiplier, ent_multiplier).
META_REWARD_MODES: dict[str, tuple[float, float]] = {
    "default": (1.0, 1.0),  # the paper's listing: reward + entropy
    "entropy": (0.0, 1.0),  # entropy only
    "reward": (1.0, 0.0),  # reward only
    "mix": (0.5, 0.5),  # 50/50 mixture
}


# --------------------------------------------------------------------------- pure functions


def meta_values(quant: int) -> torch.Tensor:
    """The values the categorical chooses among: ``linspace(0, 1, quant)`` (5 -> 0, .25, .5, .75, 1)."""
    if quant < 2:
        raise ValueError(f"meta_action_quant must be at least 2, got {quant}")
    return torch.linspace(0.0, 1.0, quant)


def replan_probability(index: torch.Tensor | int, quant: int) -> torch.Tensor | float:
    """Categorical index -> p = index / (quant - 1) -> replan probability p^2 (the paper's squash)."""
    p = index / (quant - 1)
    return p * p


def replan_draw(replan_prob: torch.Tensor | float, u: torch.Tensor | float) -> torch.Tensor | bool:
    """Replan iff ``u < p^2`` with ``u ~ U(0, 1)`` (so p = 0 never and p = 1 always replans)."""
    return u < replan_prob


def meta_observation(
    embed: torch.Tensor,
    feat: torch.Tensor,
    step_fraction: float,
    greedy_action: torch.Tensor,
    plan_fraction: float,
    in_plan: bool,
    plan_final_feat: torch.Tensor,
) -> torch.Tensor:
    """The PPO observation ``[1, E + F + 1 + A + 1 + 1 + F]`` (paper, Method, in this order).

    ``embed [1, E]``, ``feat [1, F]`` (posterior), ``greedy_action [1, A]``,
    ``plan_final_feat [1, F]`` (zeros when no plan is active); ``step_fraction`` = step in episode
    / time limit; ``plan_fraction`` = plan actions already executed / plan length.
    """
    scalars = torch.tensor([[step_fraction]], device=feat.device, dtype=feat.dtype)
    plan = torch.tensor([[plan_fraction, float(in_plan)]], device=feat.device, dtype=feat.dtype)
    return torch.cat([embed.to(feat.dtype), feat, scalars, greedy_action.to(feat.dtype), plan, plan_final_feat], -1)


def observation_dim(embed_dim: int, feat_dim: int, action_dim: int) -> int:
    return embed_dim + 2 * feat_dim + action_dim + 3


def meta_rewards(
    base_rewards: np.ndarray,
    entropies: np.ndarray,
    dones: np.ndarray,
    seq_length: int,
    rew_multiplier: float = 1.0,
    ent_multiplier: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Sequence-level meta rewards (paper, Eq. meta_reward) for a time-ordered record ``[T]``.

        r_meta_t = (L / 2) * sum_{t' = t .. t + L} (rew_multiplier * r_base_t' + ent_multiplier * H_t')

    ``r_base_t'`` is the env reward that followed the action at step t', ``H_t'`` the entropy of
    the prior p(z_t' | h_t') at step t' and ``dones[t'] = 1`` marks the last step of an episode.

    * The range is inclusive: L + 1 terms, from t itself through t + L.
    * Cut at episode ends: the sum stops at the first step t' >= t whose ``done`` is set; that
      step (the episode's last) is included, nothing after it is (no terms from the next episode).
      Near an episode's end the sum therefore has fewer than L + 1 terms; it is not rescaled.
    * A meta reward exists once its steps do: when t + L is recorded, or an episode end lies in
      t .. t + L. Otherwise it is NaN and ``ready[t]`` is False (only the newest steps).

    Returns ``(rewards [T] float64, ready [T] bool)``.
    """
    if seq_length < 1:
        raise ValueError(f"seq_length must be at least 1, got {seq_length}")
    base = np.asarray(base_rewards, np.float64)
    ent = np.asarray(entropies, np.float64)
    done = np.asarray(dones).astype(bool)
    size = base.shape[0]
    signal = rew_multiplier * base + ent_multiplier * ent
    out = np.full(size, np.nan)
    ready = np.zeros(size, bool)
    for t in range(size):
        total = 0.0
        complete = False
        for k in range(t, t + seq_length + 1):
            if k >= size:
                break
            total += signal[k]
            if done[k] or k == t + seq_length:
                complete = True
                break
        if complete:
            out[t] = 0.5 * seq_length * total
            ready[t] = True
    return out, ready


# --------------------------------------------------------------------------- networks


class CategoricalPolicy(nn.Module):
    """``obs [B, D] -> torch.distributions.Categorical`` over ``quant`` values."""

    def __init__(self, in_dim: int, quant: int, num_cells: int):
        super().__init__()
        self.net = ppo.mlp(in_dim, quant, num_cells, out_gain=POLICY_OUT_GAIN)
        with torch.no_grad():
            bias = torch.zeros(quant)
            bias[1:-1] = INTERMEDIATE_BIAS
            self.net[-1].bias.copy_(bias)

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)

    def forward(self, obs: torch.Tensor) -> torch.distributions.Categorical:
        return torch.distributions.Categorical(logits=self.net(obs))


class ReturnStats(nn.Module):
    """EMA of the mean and variance of the meta critic's GAE returns (the optional normaliser).

    ``update(returns [B])`` folds one PPO batch in (the first batch sets the statistics) as a
    mixture: weight ``decay`` on the distribution so far and ``1 - decay`` on the batch, so the
    variance holds the spread *between* batches as well as within them. (An EMA of the batches'
    own variances alone missed it: a PPO batch is 32 consecutive steps, whose returns differ far
    less than returns across an episode, so the std came out a fraction of the returns' spread and
    the critic's standardised targets ran to hundreds; explained variance -332 on the bandit of
    results/cpu/meta_head/.) The critic then predicts standardised returns,
    ``value = critic(obs) * std + mean``.
    """

    def __init__(self, decay: float = 0.99, eps: float = 1e-4):
        super().__init__()
        self.register_buffer("mean", torch.zeros(()))
        self.register_buffer("var", torch.ones(()))
        self.register_buffer("count", torch.zeros(()))
        self._decay, self._eps = decay, eps

    @property
    def std(self) -> torch.Tensor:
        return (self.var + self._eps).sqrt()

    @torch.no_grad()
    def update(self, returns: torch.Tensor) -> None:
        mean, var = returns.mean(), returns.var(unbiased=False)
        decay = self._decay if self.count > 0 else 0.0
        new_mean = decay * self.mean + (1.0 - decay) * mean
        # the mixture's variance about its new mean (each part's variance plus its mean's offset)
        self.var.copy_(
            decay * (self.var + (self.mean - new_mean).square()) + (1.0 - decay) * (var + (mean - new_mean).square())
        )
        self.mean.copy_(new_mean)
        self.count.add_(1.0)


class RunningNorm(nn.Module):
    """Per-feature running mean and variance of the PPO observations, and the standardisation.

    ``update(x [B, D])`` folds a batch in (Chan et al.'s parallel merge of counts, means and
    M2: exact over every row ever folded in, in any batching); ``forward(x)`` returns
    ``clamp((x - mean) / sqrt(var + eps), -clip, clip)``. The statistics are buffers, so they
    travel in the meta-head's state dict. ``seen_until`` is the global buffer index up to which
    transitions have been folded in (:func:`train_meta_head` folds each new one in once, before
    the update that first sees it, and the statistics stay fixed during that update).

    Why: the meta observation is 3,334 features at maze_cpu sizes (embedding, features, the
    plan's final feature) on scales the world model sets; Adam's first steps on it at lr 3e-3
    moved the policy logits by tens of nats in one update (results/cpu/meta_collapse/).
    CleanRL's and Stable-Baselines3's PPO normalise observations the same way (clip 10).
    """

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("m2", torch.zeros(dim))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("seen_until", torch.zeros((), dtype=torch.int64))
        self.clip, self.eps = float(clip), float(eps)

    @property
    def var(self) -> torch.Tensor:
        return self.m2 / self.count.clamp(min=1.0).to(self.m2.dtype)

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.mean.shape[0]).to(self.mean.dtype)
        n = x.shape[0]
        if n == 0:
            return
        batch_mean = x.mean(0)
        batch_m2 = ((x - batch_mean) ** 2).sum(0)
        total = float(self.count) + n
        delta = batch_mean - self.mean
        self.mean.add_(delta * (n / total))
        self.m2.add_(batch_m2 + delta**2 * (float(self.count) * n / total))
        self.count.fill_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if float(self.count) == 0:  # nothing seen yet: the identity (acting before the first update)
            return x
        return ((x - self.mean) / (self.var + self.eps).sqrt()).clamp(-self.clip, self.clip)


class MetaHead(nn.Module):
    """The meta-planner: separate actor and critic MLPs (``num_cells`` units, 2 hidden layers,
    ReLU, He init) on ``device``, each with its own Adam (``lr``; the fused kernel on CPU and CUDA,
    7x faster than the per-tensor loop on CPU for the ~3M-parameter input layer).

    ``return_norm``: the critic predicts returns standardised by :class:`ReturnStats` (meta
    returns are thousands of nats; an unnormalised critic starting at 0 takes many updates to
    reach them). Off in the paper.
    """

    def __init__(
        self,
        obs_dim: int,
        quant: int,
        num_cells: int,
        lr: float,
        device: torch.device | str = "cpu",
        return_norm: bool = False,
        obs_norm: bool = False,
    ):
        super().__init__()
        self.quant = quant
        self.actor = CategoricalPolicy(obs_dim, quant, num_cells).to(device)
        self.critic = ppo.ValueNet(obs_dim, num_cells).to(device)
        self.return_stats = ReturnStats().to(device) if return_norm else None
        self.obs_norm = RunningNorm(obs_dim).to(device) if obs_norm else None
        self.actor_opt = ppo.adam(self.actor.parameters(), lr)
        self.critic_opt = ppo.adam(self.critic.parameters(), lr)

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs [B, D]`` as the networks see it: standardised when ``obs_norm`` is on, else as is."""
        return obs if self.obs_norm is None else self.obs_norm(obs)

    def policy(self, obs: torch.Tensor) -> torch.distributions.Categorical:
        """The meta policy at raw observations ``obs [B, D]`` (what acting and PPO both call)."""
        return self.actor(self.normalize(obs))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """The critic's value of raw observations ``obs [B, D]`` in meta-reward units -> ``[B]``."""
        value = self.critic(self.normalize(obs))
        if self.return_stats is not None:
            value = value * self.return_stats.std + self.return_stats.mean
        return value

    def optimizer_state(self) -> dict[str, Any]:
        return {"actor": self.actor_opt.state_dict(), "critic": self.critic_opt.state_dict()}

    def load_optimizer_state(self, state: Mapping[str, Any]) -> None:
        self.actor_opt.load_state_dict(state["actor"])
        self.critic_opt.load_state_dict(state["critic"])


# --------------------------------------------------------------------------- buffer


class MetaBuffer:
    """FIFO of meta-transitions, preallocated: ``capacity`` rows, the oldest overwritten first.

    Columns: ``obs [C, D]`` (on ``device``, the PPO observation), and on the host ``action``
    (categorical index), ``log_prob`` (of that index when it was sampled), ``implemented``
    (1 when the meta-head's draw sent a replan signal: the paper's flag), ``forced`` (1 when the
    replan happened whatever the meta-head chose: episode start or a used-up plan; PPO leaves
    these steps out of the policy loss),
    ``entropy`` (H(p(z_t | h_t)) of the real prior at that step), ``reward`` (the next base
    reward, the env reward that followed), ``done`` (the episode ended after that step) and
    ``meta_reward`` (see :func:`meta_rewards`; NaN until computable).

    Transitions get global indices 0, 1, 2, ... in the order they were added; transition g lives
    in row ``g % capacity``. Meta rewards are filled in order: every transition below
    :attr:`ready_until` has one.
    """

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        seq_length: int,
        rew_multiplier: float,
        ent_multiplier: float,
        device: torch.device | str = "cpu",
    ):
        if capacity <= seq_length:
            raise ValueError(f"buffer_size ({capacity}) must exceed seq_length ({seq_length})")
        if seq_length < 1:
            raise ValueError(f"seq_length must be at least 1, got {seq_length}")
        self.capacity, self.seq_length = int(capacity), int(seq_length)
        self.rew_multiplier, self.ent_multiplier = float(rew_multiplier), float(ent_multiplier)
        self.obs = torch.zeros(self.capacity, obs_dim, device=device)
        self.action = np.zeros(self.capacity, np.int64)
        self.log_prob = np.zeros(self.capacity, np.float32)
        self.implemented = np.zeros(self.capacity, np.float32)
        self.forced = np.zeros(self.capacity, np.float32)
        self.entropy = np.zeros(self.capacity, np.float32)
        self.reward = np.zeros(self.capacity, np.float32)
        self.done = np.zeros(self.capacity, np.float32)
        self.meta_reward = np.full(self.capacity, np.nan, np.float32)
        self.total = 0  # transitions ever added
        self.ready_until = 0  # global index: every transition below it has its meta reward
        self.valid_from = 0  # global index of the oldest stored transition a checkpoint restored

    # ------------------------------------------------------------------ sizes

    def __len__(self) -> int:
        return self.total - self.oldest

    @property
    def oldest(self) -> int:
        """Global index of the oldest transition still stored."""
        return max(0, self.total - self.capacity, self.valid_from)

    @property
    def num_ready(self) -> int:
        return self.ready_until - self.oldest

    # ------------------------------------------------------------------ writing

    def add(
        self,
        obs: torch.Tensor,
        action: int,
        log_prob: float,
        implemented: bool,
        forced: bool,
        entropy: float,
        reward: float,
        done: bool,
    ) -> None:
        row = self.total % self.capacity
        self.obs[row].copy_(obs.reshape(-1))
        self.action[row] = action
        self.log_prob[row] = log_prob
        self.implemented[row] = float(implemented)
        self.forced[row] = float(forced)
        self.entropy[row] = entropy
        self.reward[row] = reward
        self.done[row] = float(done)
        self.meta_reward[row] = np.nan
        self.total += 1
        self._advance()

    def end_episode(self) -> None:
        """Mark the newest transition as an episode end (an episode restarted without a ``done``)."""
        if self.total and self.ready_until < self.total:
            self.done[(self.total - 1) % self.capacity] = 1.0
            self._advance()

    def _advance(self) -> None:
        """Compute every meta reward whose steps now exist, oldest first (a few per step)."""
        L = self.seq_length
        while self.ready_until < self.total:
            t = self.ready_until
            total, complete = 0.0, False
            for k in range(t, min(t + L, self.total - 1) + 1):
                row = k % self.capacity
                total += self.rew_multiplier * float(self.reward[row]) + self.ent_multiplier * float(self.entropy[row])
                if self.done[row] or k == t + L:
                    complete = True
                    break
            if not complete:
                return
            self.meta_reward[t % self.capacity] = 0.5 * L * total
            self.ready_until += 1

    # ------------------------------------------------------------------ reading

    def rows(self, start: int, stop: int) -> np.ndarray:
        """Rows of global indices ``start .. stop - 1``."""
        return np.arange(start, stop) % self.capacity

    def newest_ready(self, count: int) -> tuple[int, int]:
        """Global range ``[start, stop)`` of the newest ``count`` ready transitions (0 = all)."""
        stop = self.ready_until
        start = self.oldest if count <= 0 else max(self.oldest, stop - count)
        return start, stop

    def update_window(self, count: int, trained_until: int | None) -> tuple[int, int]:
        """Global range ``[start, stop)`` a PPO update trains on: the newest ``count`` ready
        transitions (0 = all), reaching back to ``trained_until`` (the previous update's stop; None
        before the first update) when older ones no update has seen are still waiting.

        Why: an episode end gives its last L transitions their meta rewards at once, so between two
        updates ``plan_train_every`` + L may become ready; a fixed window of the newest ``count``
        would skip L of them at every episode end (and train on the next episode's first L twice).
        """
        start, stop = self.newest_ready(count)
        if count > 0 and trained_until is not None:
            start = max(self.oldest, min(start, trained_until))
        return start, stop

    # ------------------------------------------------------------------ state

    def state_dict(self, keep: int | None = None) -> dict[str, Any]:
        """The newest ``keep`` stored transitions (None: all stored) in time order, and the counters.

        A full dmc_vision buffer is 32768 x 11273 floats (1.5 GB); a checkpoint only needs what
        later updates can still read (see ``Planner.state_dict``).
        """
        first = self.oldest if keep is None else max(self.oldest, self.total - int(keep))
        rows = self.rows(first, self.total)
        index = torch.as_tensor(rows, device=self.obs.device)
        return {
            "obs": self.obs[index].cpu(),
            "action": self.action[rows].copy(),
            "log_prob": self.log_prob[rows].copy(),
            "implemented": self.implemented[rows].copy(),
            "forced": self.forced[rows].copy(),
            "entropy": self.entropy[rows].copy(),
            "reward": self.reward[rows].copy(),
            "done": self.done[rows].copy(),
            "meta_reward": self.meta_reward[rows].copy(),
            "first": first,
            "total": self.total,
            "ready_until": self.ready_until,
            "capacity": self.capacity,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if int(state["capacity"]) != self.capacity or state["obs"].shape[1:] != self.obs.shape[1:]:
            raise ValueError(
                f"planner buffer checkpoint has capacity {state['capacity']} and obs "
                f"{tuple(state['obs'].shape[1:])}; this planner has {self.capacity} and "
                f"{tuple(self.obs.shape[1:])} (changed buffer_size or model sizes?)"
            )
        self.total, self.ready_until = int(state["total"]), int(state["ready_until"])
        self.valid_from = int(state["first"])
        rows = self.rows(self.oldest, self.total)
        index = torch.as_tensor(rows, device=self.obs.device)
        self.obs[index] = state["obs"].to(self.obs.device)
        for name in ("action", "log_prob", "implemented", "forced", "entropy", "reward", "done", "meta_reward"):
            # Checkpoints from before the `forced` column: their rows train as they did then.
            getattr(self, name)[rows] = state[name] if name in state else 0.0


# --------------------------------------------------------------------------- training


# Where the meta policy's advantage comes from (train_meta_head's ``advantage``):
# - gae: GAE(gamma, lmbda) on the critic's values, the paper's listing and every PPO's;
# - reward: the step's meta reward itself, standardised per PPO minibatch as every advantage is, so
#   the minibatch's mean is the baseline. The meta reward is already an (L + 1)-step return of what
#   followed the choice; a critic's value of a discounted sum of such returns is ~1/(1 - gamma) times
#   larger, and its share of GAE (std 423-1118 over a window against a choice worth <= 6 in the
#   maze-stream bandit, gamma 0.9) drowned the choice (results/cpu/meta_head/).
ADVANTAGES = ("gae", "reward")


def _newest_states(head: MetaHead, buffer: MetaBuffer, count: int) -> torch.Tensor:
    """The newest ``count`` stored observations (fewer if fewer are stored), as the networks see them."""
    rows = buffer.rows(max(buffer.oldest, buffer.total - count), buffer.total)
    return head.normalize(buffer.obs[torch.as_tensor(rows, device=buffer.obs.device)])


def train_meta_head(
    head: MetaHead,
    buffer: MetaBuffer,
    window: tuple[int, int],
    gamma: float,
    lmbda: float,
    num_epochs: int,
    sub_batch_size: int,
    clip_epsilon: float,
    entropy_eps: float,
    should_stop=None,
    target_kl: float | None = None,
    max_grad_norm: float | None = None,
    advantage: str = "gae",
    kl_overshoot: str = "undo",
    kl_states: int = 0,
) -> dict[str, float]:
    """One PPO update of ``head`` on the ready transitions of ``window``, a global range
        ``[start, stop)`` (:meth:`MetaBuffer.update_window`).

        GAE(gamma, lmbda) runs over them in time order with the stored ``done`` flags; the value of
        the step after the last one bootstraps it (that step is always recorded: a meta reward needs
        t + L, or an episode end). Forced steps stay in the GAE (their rewards count in the returns
        of the steps before them) and in the value loss, but not in the policy loss: the meta-head's
        choice there caused nothing. Returns the :func:`ppo.ppo_update` metrics plus batch
        statistics: the critic's explained variance of the returns (before the update), the mean
        and std of the value targets (meta-reward units), the share of policy steps, and the policy
        after the update on the window's policy steps: ``entropy_final`` and ``approx_kl_final``
        (mean of stored minus new log-prob: how far this update moved the policy from the one that
        acted).

        With ``head.obs_norm``, every stored transition not yet folded into the running statistics
        (from the last update's ``seen_until``, or the oldest stored, to ``stop``) is folded in first;
        the statistics then stay fixed for the update. ``kl_states`` > 0: the trust region's after-step
    check averages over the newest ``kl_states`` stored states (the window's among them) instead of
    the window's alone. ``target_kl``, ``kl_overshoot`` and ``max_grad_norm`` go to
        :func:`ppo.ppo_update` (None or 0: off). ``advantage`` (:data:`ADVANTAGES`): ``gae`` gives the
        policy the GAE advantages; ``reward`` the meta rewards themselves (the critic still learns the
        GAE returns, and its explained variance is reported, but the policy does not read it).
    """
    if advantage not in ADVANTAGES:
        raise ValueError(f"advantage must be one of {', '.join(ADVANTAGES)}, got {advantage!r}")
    start, stop = window
    if not buffer.oldest <= start <= stop <= buffer.ready_until:
        raise ValueError(
            f"window [{start}, {stop}) is not within the ready transitions [{buffer.oldest}, {buffer.ready_until})"
        )
    if stop <= start:
        return {}
    device = buffer.obs.device
    if head.obs_norm is not None:
        first = max(buffer.oldest, int(head.obs_norm.seen_until))
        if first < stop:
            head.obs_norm.update(buffer.obs[torch.as_tensor(buffer.rows(first, stop), device=device)])
            head.obs_norm.seen_until.fill_(stop)
    rows = buffer.rows(start, stop)
    index = torch.as_tensor(rows, device=device)
    obs = buffer.obs[index]
    done = torch.as_tensor(buffer.done[rows])
    with torch.no_grad():
        values = head.value(obs)
        if stop < buffer.total:
            bootstrap = head.value(buffer.obs[stop % buffer.capacity].unsqueeze(0))
        else:  # every stored transition is ready, so the newest one ended an episode
            bootstrap = torch.zeros(1, device=device)
    next_values = torch.cat([values[1:], bootstrap])
    rewards = torch.as_tensor(buffer.meta_reward[rows], device=device)
    advantages, returns = ppo.gae(rewards, values, next_values, done.to(device), gamma, lmbda)
    if advantage == "reward":
        advantages = rewards.to(advantages.dtype)
    targets = returns
    if head.return_stats is not None:  # the critic learns standardised returns
        head.return_stats.update(returns)
        targets = (returns - head.return_stats.mean) / head.return_stats.std
    policy_mask = torch.as_tensor(1.0 - buffer.forced[rows], device=device)
    batch = {
        "obs": obs,
        "action": torch.as_tensor(buffer.action[rows], device=device),
        "log_prob": torch.as_tensor(buffer.log_prob[rows], device=device),
        "advantage": advantages,
        "return": targets,
        "policy_mask": policy_mask,
    }
    # PPO sees the standardised observations (the statistics fixed above); the critic's targets
    # are already in its own units, so it is called bare.
    batch["obs"] = head.normalize(obs)
    metrics = ppo.ppo_update(
        head.actor,
        head.critic,
        (head.actor_opt, head.critic_opt),
        batch,
        num_epochs,
        sub_batch_size,
        clip_epsilon,
        entropy_eps,
        should_stop=should_stop,
        target_kl=target_kl,
        max_grad_norm=max_grad_norm,
        policy_parameters=list(head.actor.parameters()),
        kl_overshoot=kl_overshoot,
        kl_obs=_newest_states(head, buffer, kl_states) if kl_states > 0 and target_kl else None,
    )
    with torch.no_grad():
        after = head.actor(batch["obs"])
        new_log_prob = after.log_prob(batch["action"])
        mask = policy_mask if float(policy_mask.sum()) > 0 else None
        metrics.update(
            entropy_final=float(ppo.masked_mean(after.entropy(), mask)),
            approx_kl_final=float(ppo.masked_mean(batch["log_prob"] - new_log_prob, mask)),
        )
    metrics.update(
        batch_size=float(stop - start),
        reward_mean=float(rewards.mean()),
        advantage_std=float(advantages.std(unbiased=False)) if advantages.numel() > 1 else 0.0,
        explained_variance=ppo.explained_variance(values, returns),
        value_target_mean=float(returns.mean()),
        value_target_std=float(returns.std(unbiased=False)),
        policy_fraction=float(policy_mask.mean()),
    )
    if head.return_stats is not None:
        metrics.update(return_norm_mean=float(head.return_stats.mean), return_norm_std=float(head.return_stats.std))
    return metrics
