"""Batched imagination of candidate plans, their scores and the choice of the best one.

From a posterior state ``[1]`` the rollout expands to N = ``plan_choices`` candidates and rolls
H = ``plan_max_horizon`` steps through the prior: at step h every candidate samples
``a_h ~ actor(feat(s_h))`` and moves to ``s_{h+1} = rssm.img_step(s_h, a_h)`` (a sampled prior
latent), all N in one forward. It keeps, time-major ``[H, N, ...]``:

* ``actions[h]`` - a_h, the action taken from s_h (``actions[0]`` is executed at the real state);
* ``feats[h]`` - feat(s_{h+1}), the state that action reaches;
* ``rewards[h]`` - the reward head's mode at s_{h+1} (DreamerV3's reward of reaching it);
* ``entropies[h]`` - H(p(z_{h+1} | h_{h+1})) = ``rssm.get_dist(prior_{h+1}).entropy()``, or what
  the caller's ``entropy_fn(s_h, a_h, s_{h+1})`` says about that step;
* ``novelties[h]`` - ``novelty_fn(s_h, a_h, s_{h+1})`` when ``novelty_weight`` is not 0 (else 0):
  e.g. an ensemble's disagreement about where a_h leads from s_h.

Score (paper, Eq. plan_selection): sum over the H imagined steps of ``lambda_r * r_hat +
lambda_H * H`` (+ ``lambda_N * novelty``, beyond the paper). With ``continue_weight`` (beyond the
paper) step h's terms are weighted by the continue head's probability that the imagined episode
is still running when step h is taken, ``w_0 = 1, w_h = prod_{k=1..h} c(s_k)`` (DreamerV3's own
weighting of imagined steps, without its discount): a horizon that runs past the episode's end
then scores what the model imagines after the end by how likely it is to happen. The paper's sum also has a t' = t
term, the current real state; it is the same for every candidate and cannot change the argmax, so
it is left out. The entropies (and novelties) are taken step by step; the reward head runs once on
all H * N states after the loop.

Engineering: everything runs under ``torch.inference_mode()`` (``no_grad`` at precision 16); outputs go into buffers
preallocated on the first call and reused by every later call (a result's tensors are views
valid until the next call: copy what you keep). On CUDA the whole call (rollout, scores,
argmax, plan extraction, summary) is captured once as a CUDA graph and replayed; if capture
fails, a warning is issued and the call runs eagerly from then on. On CPU it runs eagerly.
``precision=16`` runs the call under bfloat16 autocast (the matmuls in bf16; the distributions,
scores and buffers stay fp32): about 2x faster on a CPU with AMX, at a small score error that can
flip the argmax between near-tied candidates (:func:`rescore_fp32` measures it).

Ground floor: imports torch only; the RSSM, the reward head, the actor and the step scorers
(``entropy_fn``, ``novelty_fn``: ``(state, action, next_state) -> [N]``) are arguments.
"""

from __future__ import annotations

import contextlib
import warnings
from typing import Callable, Mapping

import torch

State = Mapping[str, torch.Tensor]

# Names of the summary vector's entries (RolloutResult.summary), in order.
SUMMARY_NAMES = (
    "chosen_score",
    "chosen_entropy",
    "chosen_reward",
    "candidate_score",
    "candidate_entropy",
    "candidate_reward",
    "candidate_score_std",
    "candidate_entropy_std",
    "candidate_reward_std",
    "candidate_mode_distance",
    "chosen_mode_rank",
    "chosen_novelty",
    "candidate_novelty",
    "candidate_novelty_std",
)
# The entries that are only meaningful when the score has a novelty term (novelty_weight != 0).
NOVELTY_SUMMARY_NAMES = ("chosen_novelty", "candidate_novelty", "candidate_novelty_std")


def plan_scores(
    rewards: torch.Tensor,
    entropies: torch.Tensor,
    reward_weight: float = 1.0,
    entropy_weight: float = 1.0,
    novelties: torch.Tensor | None = None,
    novelty_weight: float = 0.0,
    step_weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """``sum_h w[h] (reward_weight * rewards[h] + entropy_weight * entropies[h] + novelty_weight *
    novelties[h])``: ``[H, N] -> [N]``; ``w`` is ``step_weights [H, N]`` (default 1: the paper's
    plain sum); without ``novelties`` (or with ``novelty_weight`` 0) the paper's two-term score."""
    score = reward_weight * rewards + entropy_weight * entropies
    if novelties is not None and novelty_weight != 0.0:
        score = score + novelty_weight * novelties
    if step_weights is not None:
        score = score * step_weights
    return score.sum(0)


def continue_weights(continues: torch.Tensor) -> torch.Tensor:
    """``continues [H, N]``, the continue head's probability at s_1 .. s_H -> ``[H, N]`` weights of
    the steps a_0 .. a_{H-1}: 1 for the first (taken from the real state), then the running product
    ``prod_{k=1..h} continues[k - 1]``: the probability that the episode is still running at s_h."""
    ones = torch.ones_like(continues[:1])
    return torch.cat([ones, torch.cumprod(continues[:-1], 0)], 0)


def select_plan(scores: torch.Tensor) -> torch.Tensor:
    """Index of the best candidate (the first one on ties): ``[N] -> []`` long."""
    return scores.argmax()


class RolloutResult:
    """Views of the rollout's buffers (valid until the next call).

    ``actions [H, N, A]``, ``feats [H, N, F]``, ``rewards [H, N]``, ``entropies [H, N]``,
    ``novelties [H, N]`` (zeros without a novelty term), ``step_weights [H, N]`` (ones without
    ``continue_weight``), ``scores [N]``, ``best []`` (long),
    ``plan_actions [H, A]`` and ``final_feat [F]`` of the best candidate, ``summary [14]``
    (:data:`SUMMARY_NAMES`: the chosen plan's score, its per-step mean
    entropy and reward; the same three averaged over all candidates and their std across the N
    candidates (per-candidate means for entropy and reward); the mean L2 distance of the
    candidates' first actions from the actor's mode at the start state; and ``chosen_mode_rank``,
    the fraction of candidates whose first action lies strictly closer to that mode than the
    chosen one's: 0 when the planner picks the actor's own most likely move, about 0.5 when its
    choice is unrelated to it); then the chosen plan's per-step mean novelty, the same over all
    candidates and its std across them (0 without a novelty term)).
    """

    __slots__ = (
        "actions",
        "feats",
        "rewards",
        "entropies",
        "novelties",
        "step_weights",
        "scores",
        "best",
        "plan_actions",
        "final_feat",
        "summary",
    )

    def __init__(self, **buffers: torch.Tensor):
        for name in self.__slots__:
            setattr(self, name, buffers[name])

    def summary_dict(self) -> dict[str, float]:
        return dict(zip(SUMMARY_NAMES, self.summary.tolist()))


class CandidateRollout:
    """Imagine ``num_candidates`` x ``horizon`` from one state and pick the best plan.

    ``rollout(rssm, reward_head, actor, start) -> RolloutResult`` with ``start`` a state dict of
    ``[1, ...]`` tensors (a posterior from ``rssm.obs_step``). ``novelty_weight``: the weight of a
    third score term (0: none; then no ``novelty_fn`` is needed or called). ``continue_weight``:
    weight each step by the continue head's survival probability (:func:`continue_weights`; the
    call then needs ``continue_head``). ``cuda_graph``: capture
    on CUDA (True), or always run eagerly (False). ``precision``: 32, or 16 for bfloat16 autocast.
    """

    def __init__(
        self,
        num_candidates: int,
        horizon: int,
        reward_weight: float = 1.0,
        entropy_weight: float = 1.0,
        novelty_weight: float = 0.0,
        cuda_graph: bool = True,
        precision: int = 32,
        continue_weight: bool = False,
    ):
        if num_candidates < 1 or horizon < 1:
            raise ValueError(f"plan_choices ({num_candidates}) and plan_max_horizon ({horizon}) must be at least 1")
        if precision not in (16, 32):
            raise ValueError(f"plan_precision must be 32 (fp32) or 16 (bfloat16 autocast), got {precision!r}")
        self.precision = int(precision)
        self.num_candidates, self.horizon = int(num_candidates), int(horizon)
        self.reward_weight, self.entropy_weight = float(reward_weight), float(entropy_weight)
        self.novelty_weight = float(novelty_weight)
        self.continue_weight = bool(continue_weight)
        self.cuda_graph = cuda_graph
        self._key = None  # what the buffers (and the graph) were built for
        self._buffers: dict[str, torch.Tensor] = {}
        self._graph = None
        self._static_start: dict[str, torch.Tensor] = {}
        self.graph_failed = False
        self.graphed = False  # whether the last call replayed a CUDA graph

    # ------------------------------------------------------------------ public

    def __call__(
        self,
        rssm,
        reward_head: Callable,
        actor: Callable,
        start: State,
        entropy_fn: Callable | None = None,
        novelty_fn: Callable | None = None,
        continue_head: Callable | None = None,
    ) -> RolloutResult:
        """Score functions of one imagined step, ``fn(state, action, next_state) -> [N]`` with
        ``state`` s_h and ``next_state`` s_{h+1} = ``rssm.img_step(s_h, a_h)`` (state dicts ``[N]``)
        and ``action`` a_h ``[N, A]``: ``entropy_fn`` the uncertainty term (default: the prior
        entropy H(p(z_{h+1} | h_{h+1})) of ``next_state``), ``novelty_fn`` the novelty term (needed
        when ``novelty_weight`` is not 0). ``continue_head`` (``feat -> dist`` with ``.mean() [N, 1]``,
        the world model's continue head): needed with ``continue_weight``. On CUDA the graph
        captured on the first call keeps the functions of that call: pass the same ones every time."""
        if self.novelty_weight != 0.0 and novelty_fn is None:
            raise ValueError(
                f"novelty_weight is {self.novelty_weight}: the rollout needs a novelty_fn(state, action, "
                f"next_state) -> [N] (plan_novelty_weight needs the agent's disagreement ensemble)"
            )
        if self.continue_weight and continue_head is None:
            raise ValueError(
                "continue_weight is on (plan_continue_weight): the rollout needs the world model's continue head "
                "(continue_head=feat -> dist with .mean())"
            )
        self._continue_head = continue_head if self.continue_weight else None
        self._entropy_fn = entropy_fn or (lambda state, action, next_state: rssm.get_dist(next_state).entropy())
        self._novelty_fn = novelty_fn
        with self._no_grad():
            # The precision is part of the key: buffers made under inference_mode (fp32) cannot be
            # written under no_grad (bf16), and a graph captured under one autocast serves only it.
            key = (self.precision, id(self._continue_head), *self._make_key(rssm, reward_head, actor, start))
            if key != self._key:
                self._allocate(rssm, actor, start)
                self._graph, self._key = None, key
                device = next(iter(start.values())).device
                if device.type == "cuda" and self.cuda_graph and not self.graph_failed:
                    with self._autocast(device):
                        self._capture(rssm, reward_head, actor, start)
            if self._graph is not None:
                for name, value in start.items():
                    self._static_start[name].copy_(value)
                self._graph.replay()
                self.graphed = True
            else:
                with self._autocast(next(iter(start.values())).device):
                    self._run(rssm, reward_head, actor, start)
                self.graphed = False
        return self._result()

    # ------------------------------------------------------------------ internals

    def _no_grad(self):
        """``inference_mode`` at fp32; ``no_grad`` at precision 16, because autocast caches its
        casts of the weights (once per call instead of once per step: 16x fewer copies of every
        weight matrix) only outside inference mode."""
        return torch.no_grad() if self.precision == 16 else torch.inference_mode()

    def _autocast(self, device: torch.device):
        """bfloat16 autocast at precision 16 (each weight is cast once per call: autocast caches
        the casts of leaf parameters until the outermost autocast exits); otherwise nothing."""
        if self.precision == 16:
            # No cache on CUDA: casts cached across a graph capture would outlive it (PyTorch's
            # CUDA-graph notes ask for cache_enabled=False); there the casts are cheap anyway.
            return torch.autocast(device.type, dtype=torch.bfloat16, cache_enabled=device.type != "cuda")
        return contextlib.nullcontext()

    @staticmethod
    def _make_key(rssm, reward_head, actor, start: State):
        """What a graph depends on: the modules, where their weights live (a graph reads fixed
        addresses; optimiser steps and load_state_dict write in place, ``.to()`` does not) and the
        start state's layout."""

        def where(module):
            first = next(module.parameters(), None) if hasattr(module, "parameters") else None
            return id(module), None if first is None else (first.data_ptr(), first.dtype)

        shapes = tuple((k, tuple(v.shape), v.dtype, str(v.device)) for k, v in sorted(start.items()))
        return where(rssm), where(reward_head), where(actor), shapes

    def _allocate(self, rssm, actor, start: State) -> None:
        """Preallocate the ``[H, N, ...]`` buffers; their shapes come from one probe step on a
        single row, run with the RNG state saved and restored so it draws nothing."""
        H, N = self.horizon, self.num_candidates
        device = next(iter(start.values())).device
        cuda = (
            [device.index if device.index is not None else torch.cuda.current_device()] if device.type == "cuda" else []
        )
        with torch.random.fork_rng(devices=cuda):
            feat = rssm.get_feat(start)
            action = actor(feat).sample()
            state = rssm.img_step(dict(start), action)
            next_feat = rssm.get_feat(state)
        empty = lambda *shape, dtype=torch.float32: torch.zeros(*shape, device=device, dtype=dtype)
        self._buffers = {
            "actions": empty(H, N, action.shape[-1], dtype=action.dtype),
            "feats": empty(H, N, next_feat.shape[-1], dtype=next_feat.dtype),
            "rewards": empty(H, N),
            "entropies": empty(H, N),
            "novelties": empty(H, N),
            "step_weights": torch.ones(H, N, device=device),
            "scores": empty(N),
            "best": torch.zeros((), device=device, dtype=torch.long),
            "plan_actions": empty(H, action.shape[-1], dtype=action.dtype),
            "final_feat": empty(next_feat.shape[-1], dtype=next_feat.dtype),
            "summary": empty(len(SUMMARY_NAMES)),
        }

    def _run(self, rssm, reward_head: Callable, actor: Callable, start: State) -> None:
        """The whole call, writing only into the preallocated buffers (graph-capturable: no host
        synchronisation, static shapes).

        The prior entropy is taken step by step, while the step's logits are still in cache (on
        CPU that is ~2x cheaper than one pass over all H * N priors at the end); the reward head
        runs once on all H * N features (one large matmul instead of H small ones). The novelty
        (when on) is taken step by step too: it may need the state an action is taken from.
        """
        b = self._buffers
        H, N = self.horizon, self.num_candidates
        state = {k: v.expand(N, *v.shape[1:]) for k, v in start.items()}
        feat = rssm.get_feat(state)
        start_mode = actor(feat[:1]).mode()  # [1, A]: what the actor alone would do
        novelty = self.novelty_weight != 0.0
        for h in range(H):
            action = actor(feat).sample()
            next_state = rssm.img_step(state, action)
            feat = rssm.get_feat(next_state)
            b["actions"][h].copy_(action)
            b["feats"][h].copy_(feat)
            b["entropies"][h].copy_(self._entropy_fn(state, action, next_state).reshape(N))
            if novelty:
                b["novelties"][h].copy_(self._novelty_fn(state, action, next_state).reshape(N))
            state = next_state
        b["rewards"].copy_(reward_head(b["feats"].reshape(H * N, -1)).mode().reshape(H, N))
        if self._continue_head is not None:
            continues = self._continue_head(b["feats"].reshape(H * N, -1)).mean().reshape(H, N)
            b["step_weights"].copy_(continue_weights(continues.float()))
        b["scores"].copy_(
            plan_scores(
                b["rewards"],
                b["entropies"],
                self.reward_weight,
                self.entropy_weight,
                b["novelties"] if novelty else None,
                self.novelty_weight,
                b["step_weights"] if self._continue_head is not None else None,
            )
        )
        best = select_plan(b["scores"])
        b["best"].copy_(best)
        pick = best.reshape(1)
        b["plan_actions"].copy_(b["actions"].index_select(1, pick).squeeze(1))
        b["final_feat"].copy_(b["feats"][H - 1].index_select(0, pick).squeeze(0))
        chosen = torch.stack(
            [
                b["scores"].index_select(0, pick).squeeze(0),
                b["entropies"].index_select(1, pick).mean(),
                b["rewards"].index_select(1, pick).mean(),
            ]
        )
        means = torch.stack([b["scores"].mean(), b["entropies"].mean(), b["rewards"].mean()])
        spreads = torch.stack(
            [
                b["scores"].std(correction=0),
                b["entropies"].mean(0).std(correction=0),
                b["rewards"].mean(0).std(correction=0),
            ]
        )
        mode_distance = (b["actions"][0].float() - start_mode.float()).norm(dim=-1)  # [N]
        closer = (mode_distance < mode_distance.index_select(0, pick)).float().mean()
        novelties = torch.stack(
            [
                b["novelties"].index_select(1, pick).mean(),
                b["novelties"].mean(),
                b["novelties"].mean(0).std(correction=0),
            ]
        )
        b["summary"].copy_(torch.cat([chosen, means, spreads, torch.stack([mode_distance.mean(), closer]), novelties]))

    def _capture(self, rssm, reward_head: Callable, actor: Callable, start: State) -> None:
        self._static_start = {k: v.clone() for k, v in start.items()}
        try:
            side = torch.cuda.Stream()
            side.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(side):
                for _ in range(2):  # warm-up: cuBLAS handles, allocator, lazy inits
                    self._run(rssm, reward_head, actor, self._static_start)
            torch.cuda.current_stream().wait_stream(side)
            graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(graph):
                self._run(rssm, reward_head, actor, self._static_start)
            self._graph = graph
        except Exception as error:  # an optimisation only: fall back to eager, once and loudly
            self.graph_failed = True
            self._graph = None
            warnings.warn(
                f"planner: CUDA graph capture failed ({type(error).__name__}: {error}); planning runs eagerly"
            )
            torch.cuda.synchronize()
            self._allocate(rssm, actor, start)

    def _result(self) -> RolloutResult:
        return RolloutResult(**self._buffers)

    @property
    def allocated(self) -> bool:
        return bool(self._buffers)


def rescore_fp32(
    rssm,
    reward_head: Callable,
    start: State,
    result: RolloutResult,
    reward_weight: float = 1.0,
    entropy_weight: float = 1.0,
) -> dict[str, torch.Tensor]:
    """Score a finished rollout's candidates again in fp32, along the same trajectories.

    The rollout's sampled actions ``result.actions`` and latents (the ``stoch`` part of
    ``result.feats``) are replayed through the fp32 recurrence: ``h_{h+1} = f(h_h, z_h, a_h)``,
    the prior entropy of ``h_{h+1}`` and the reward at ``(z_{h+1}, h_{h+1})``. The difference from
    the rollout's own scores is therefore the precision's error only, not the sampling's. For the
    default entropy term (the prior's), without a novelty term; the rollout's ``step_weights`` are
    reused as they are (ones unless ``continue_weight``).

    -> ``scores [N]`` (fp32), ``score_error [N]`` (rollout minus fp32), ``agree []`` (1. when both
    pick the same candidate), ``regret []`` (fp32 score of the best candidate minus that of the
    rollout's choice, >= 0).
    """
    with torch.inference_mode():
        H, N = result.actions.shape[:2]
        state = {k: v.expand(N, *v.shape[1:]).float() for k, v in start.items()}
        feats = result.feats.float()
        entropies = torch.empty(H, N, device=feats.device)
        for h in range(H):
            state = rssm.img_step(state, result.actions[h].float(), sample=False)  # draws nothing
            entropies[h] = rssm.get_dist(state).entropy().reshape(N)
            stoch = feats[h, :, : rssm.stoch_flat]  # the latent the rollout sampled
            state["stoch"] = stoch.reshape(N, rssm.stoch, rssm.discrete) if rssm.discrete else stoch
            feats[h] = rssm.get_feat(state)
        rewards = reward_head(feats.reshape(H * N, -1)).mode().reshape(H, N)
        scores = plan_scores(rewards, entropies, reward_weight, entropy_weight, step_weights=result.step_weights)
        best = select_plan(scores)
        chosen = result.best
        return {
            "scores": scores,
            "score_error": result.scores - scores,
            "agree": (best == chosen).float(),
            "regret": scores[best] - scores[chosen],
        }
