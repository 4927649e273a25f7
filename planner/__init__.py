"""The paper's planner: entropy-seeking imagined plans, kept or replaced by a PPO meta-head.

Every env step (paper, Method and Appendix "Planning Algorithm")::

    meta-head sees (embed, feat, step/T, greedy action, plan position/H, in-plan, plan's final feat)
      -> samples p in {0, .25, .5, .75, 1}; replan iff u < p^2, u ~ U(0, 1)
      -> a finished plan or an episode's first step forces a replan
    replan: imagine plan_choices candidates x plan_max_horizon steps from the posterior,
            score sum_h (plan_reward_weight * r_hat + plan_entropy_weight * H(prior)
                         [+ plan_novelty_weight * novelty]), take the argmax
    act:    the plan's next action
    record: (obs, p index, log-prob, replanned?, H(prior), next reward, done) -> meta buffer
    every plan_train_every steps, with buffer_minimum meta rewards ready: PPO on the meta-head

Ground floor: imports no agent module. The caller passes the RSSM (``get_feat``, ``get_dist``,
``img_step``), the reward head (``feat -> dist`` with ``.mode() [N, 1]``), the actor
(``feat -> dist`` with ``.sample()``/``.mode() [N, A]``) and, optionally, the step scorers
``entropy_fn``/``novelty_fn(state, action, next_state) -> [N]`` (e.g. an ensemble's disagreement:
the agent builds that callable; the planner never sees the ensemble).

Use from the agent's loop (one ``act`` and one ``record`` per env step, in that order)::

    planner = Planner(config, feat_dim=rssm.feat_dim, embed_dim=encoder.out_dim, action_dim=A, device=device)
    post, prior, embed = ...                       # rssm.obs_step on the new observation
    action = planner.act(rssm, reward_head, actor, post=post, prior=prior, embed=embed,
                         step_in_episode=t, time_limit=T, is_first=t == 0)
    obs, reward, terminated, truncated, _ = env.step(action[0].cpu().numpy())
    planner.record(reward, terminated or truncated)
    metrics = planner.maybe_train(env_step)          # {} unless a PPO update ran
    if done: logger.write(step, planner.episode_metrics())
    every log_every: logger.write(step, planner.log_metrics())
    checkpoint: planner.state_dict() / planner.load_state_dict(state)
"""

from __future__ import annotations

import math
import sys
import statistics
import time
from typing import Any, Callable, Mapping

import torch

from . import candidates, meta, ppo
from .candidates import CandidateRollout, plan_scores, select_plan
from .meta import META_REWARD_MODES, MetaBuffer, MetaHead, meta_rewards, replan_draw, replan_probability

__all__ = [
    "Planner",
    "PLANNER_KEYS",
    "META_REWARD_MODES",
    "CandidateRollout",
    "MetaBuffer",
    "MetaHead",
    "plan_scores",
    "select_plan",
    "meta_rewards",
    "replan_draw",
    "replan_probability",
    "candidates",
    "meta",
    "ppo",
]

# The planner's config keys and their types (names from the paper's listing, "plan_behavior").
# The values live in configs.yaml only (one source of truth, with a comment per key); the planner
# checks that it was given every key, of the right type and range. The paper also lists
# `num_meta_action_lwr: 2` ("used in CategoricalSpec"); its meaning is not given anywhere in the
# paper, so it is left out rather than guessed.
PLANNER_KEYS: dict[str, type] = {
    # candidate imagination and scoring
    "plan_max_horizon": int,
    "plan_choices": int,
    "plan_reward_weight": float,
    "plan_entropy_weight": float,
    "plan_novelty_weight": float,  # beyond the paper: a third score term (its future-work remark on novelty)
    "plan_continue_weight": bool,  # beyond the paper: weight imagined steps by the continue head's survival
    "plan_mpc": bool,
    "plan_cuda_graph": bool,
    "plan_precision": str,  # 32, 16 or auto (planner/precision.py)
    # meta-head (PPO) policy and its reward
    "meta_action_quant": int,
    "seq_length": int,
    "rew_multiplier": float,
    "ent_multiplier": float,
    "num_cells": int,
    "lr": float,
    "meta_return_norm": bool,
    # meta-head training
    "buffer_size": int,
    "buffer_minimum": int,
    "plan_train_every": int,
    "plan_update_size": int,
    "num_epochs": int,
    "sub_batch_size": int,
    "clip_epsilon": float,
    "gamma": float,
    "lmbda": float,
    "entropy_eps": float,
    # beyond the paper's listing: what keeps one PPO update from collapsing the meta policy
    "meta_obs_norm": bool,
    "meta_target_kl": float,
    "meta_kl_overshoot": str,  # undo or backtrack: what a policy step that went past meta_target_kl becomes
    "meta_kl_states": int,  # the newest stored states the trust region is measured on (0: the update's window)
    "meta_max_grad_norm": float,
    "meta_advantage": str,  # gae (the listing: GAE on the critic's values) or reward (the meta reward itself)
}


def resolve_config(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The planner's keys from ``cfg`` (a whole agent config is fine: other keys are ignored),
    with types coerced and values checked. Every key of :data:`PLANNER_KEYS` must be present:
    build ``cfg`` from configs.yaml (``configuration.load_config``), which holds the values."""
    missing = [key for key in PLANNER_KEYS if key not in cfg]
    if missing:
        raise ValueError(
            f"planner config lacks {', '.join(missing)}; pass the run's config "
            f"(configuration.load_config, from configs.yaml) or every key of planner.PLANNER_KEYS"
        )
    out = {}
    for key, kind in PLANNER_KEYS.items():
        value = cfg[key]
        try:
            if key == "plan_precision":  # a number, or the word auto
                value = value if value == "auto" else int(float(value))
            elif kind is str:
                if not isinstance(value, str):
                    raise TypeError
            elif kind is bool:
                if not isinstance(value, bool):
                    raise TypeError
            elif kind is int:
                if isinstance(value, bool) or float(value) != int(float(value)):
                    raise TypeError
                value = int(float(value))
            else:
                if isinstance(value, bool):
                    raise TypeError
                value = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"planner config key '{key}' got {value!r}; expected {kind.__name__}") from None
        out[key] = value
    positive = (
        "plan_max_horizon",
        "plan_choices",
        "meta_action_quant",
        "seq_length",
        "num_cells",
        "buffer_size",
        "plan_train_every",
        "num_epochs",
        "sub_batch_size",
    )
    for key in positive:
        if out[key] < 1:
            raise ValueError(f"planner config key '{key}' must be at least 1, got {out[key]}")
    if out["meta_action_quant"] < 2:
        raise ValueError(f"meta_action_quant must be at least 2, got {out['meta_action_quant']}")
    if out["buffer_size"] <= out["seq_length"] or out["buffer_size"] < out["buffer_minimum"]:
        raise ValueError(
            f"buffer_size ({out['buffer_size']}) must exceed seq_length ({out['seq_length']}) and "
            f"be at least buffer_minimum ({out['buffer_minimum']})"
        )
    if out["plan_update_size"] < 0 or out["buffer_minimum"] < 0:
        raise ValueError("plan_update_size and buffer_minimum must be >= 0")
    if out["plan_precision"] not in (16, 32, "auto"):
        raise ValueError(
            f"planner config key 'plan_precision' must be 32 (fp32), 16 (bfloat16) or auto, got {out['plan_precision']}"
        )
    if out["meta_advantage"] not in meta.ADVANTAGES:
        raise ValueError(
            f"planner config key 'meta_advantage' must be one of {', '.join(meta.ADVANTAGES)}, got {out['meta_advantage']!r}"
        )
    if out["meta_kl_overshoot"] not in ppo.KL_OVERSHOOTS:
        raise ValueError(
            f"planner config key 'meta_kl_overshoot' must be one of {', '.join(ppo.KL_OVERSHOOTS)}, "
            f"got {out['meta_kl_overshoot']!r}"
        )
    if out["meta_kl_states"] < 0:
        raise ValueError(
            f"planner config key 'meta_kl_states' must be >= 0 (0 = the update's window), got {out['meta_kl_states']}"
        )
    for key in ("meta_target_kl", "meta_max_grad_norm"):
        if not out[key] >= 0.0:
            raise ValueError(f"planner config key '{key}' must be >= 0 (0 = off), got {out[key]}")
    if not out["plan_novelty_weight"] >= 0.0:
        raise ValueError(f"planner config key 'plan_novelty_weight' must be >= 0, got {out['plan_novelty_weight']}")
    return out


class _Latency:
    """Wall-clock seconds of planning calls: CUDA events on CUDA (no sync in the step), else perf_counter."""

    def __init__(self, device: torch.device):
        self._cuda = device.type == "cuda"
        self._open = None
        self._events: list = []
        self.seconds: list[float] = []

    def start(self) -> None:
        if self._cuda:
            self._open = torch.cuda.Event(enable_timing=True)
            self._open.record()
        else:
            self._open = time.perf_counter()

    def stop(self) -> None:
        if self._cuda:
            end = torch.cuda.Event(enable_timing=True)
            end.record()
            self._events.append((self._open, end))
        else:
            self.seconds.append(time.perf_counter() - self._open)

    def take(self) -> list[float]:
        if self._events:
            self._events[-1][1].synchronize()
            self.seconds += [a.elapsed_time(b) / 1000.0 for a, b in self._events]
            self._events = []
        out, self.seconds = self.seconds, []
        return out


def _stats(values: list[float]) -> tuple[float, float, float]:
    mean = sum(values) / len(values)
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))
    return mean, std, max(values)


class Planner:
    """The plan state machine, the candidate rollout and the PPO meta-head with its buffer.

    ``cfg``: any mapping holding every key of :data:`PLANNER_KEYS` (the run's config);
    ``feat_dim`` = ``rssm.feat_dim``, ``embed_dim`` = the encoder's output size, ``action_dim`` A.
    """

    def __init__(
        self, cfg: Mapping[str, Any], feat_dim: int, embed_dim: int, action_dim: int, device: torch.device | str = "cpu"
    ):
        self.cfg = c = resolve_config(cfg)
        self.device = torch.device(device)
        self.feat_dim, self.embed_dim, self.action_dim = int(feat_dim), int(embed_dim), int(action_dim)
        self.horizon, self.mpc, self.quant = c["plan_max_horizon"], c["plan_mpc"], c["meta_action_quant"]
        self.rollout = CandidateRollout(
            c["plan_choices"],
            c["plan_max_horizon"],
            c["plan_reward_weight"],
            c["plan_entropy_weight"],
            c["plan_novelty_weight"],
            cuda_graph=c["plan_cuda_graph"],
            # auto: fp32 until planner.precision.choose() has measured
            precision=32 if c["plan_precision"] == "auto" else c["plan_precision"],
            continue_weight=c["plan_continue_weight"],
        )
        self.obs_dim = meta.observation_dim(self.embed_dim, self.feat_dim, self.action_dim)
        if self.mpc:
            self.head, self.buffer = None, None
        else:
            self.head = MetaHead(
                self.obs_dim,
                self.quant,
                c["num_cells"],
                c["lr"],
                self.device,
                return_norm=c["meta_return_norm"],
                obs_norm=c["meta_obs_norm"],
            )
            self.buffer = MetaBuffer(
                c["buffer_size"], self.obs_dim, c["seq_length"], c["rew_multiplier"], c["ent_multiplier"], self.device
            )
        # the current plan
        self.plan_actions = torch.zeros(self.horizon, self.action_dim, device=self.device)
        self.plan_final_feat = torch.zeros(1, self.feat_dim, device=self.device)
        self.plan_pos = 0  # plan actions already executed
        self.plan_active = False
        self._no_plan_feat = torch.zeros(1, self.feat_dim, device=self.device)
        self._pending: dict[str, Any] | None = None  # the transition act() opened, waiting for record()
        # training schedule
        self._last_train: int | None = None
        self._trained_until: int | None = None  # the last PPO update's window stop (a global buffer index)
        self.updates = 0
        # metrics
        self._episode = self._new_episode()
        self._finished_episode: dict[str, float] | None = None
        self._latency = _Latency(self.device)
        self._ppo_seconds: list[float] = []
        self._ppo_metrics: list[dict[str, float]] = []
        self._summary_sum = torch.zeros(len(candidates.SUMMARY_NAMES), device=self.device)
        self._summary_count = 0

    # ------------------------------------------------------------------ acting

    @torch.no_grad()
    def act(
        self,
        rssm,
        reward_head: Callable,
        actor: Callable,
        *,
        post: Mapping[str, torch.Tensor],
        prior: Mapping[str, torch.Tensor] | None,
        embed: torch.Tensor,
        greedy_action: torch.Tensor | None = None,
        step_in_episode: int,
        time_limit: int,
        is_first: bool,
        entropy_fn: Callable | None = None,
        novelty_fn: Callable | None = None,
        continue_head: Callable | None = None,
    ) -> torch.Tensor:
        """Keep or replace the plan, then return its next action ``[1, A]`` (a fresh tensor).

        ``post``/``prior``: the posterior and prior states ``[1]`` of this step (``rssm.obs_step``;
        ``prior`` may be None only with ``plan_mpc``); ``embed [1, E]``; ``greedy_action [1, A]``
        (default: ``actor(feat).mode()``); ``entropy_fn(state, action, next_state) -> [N]``: what an
        imagined step is scored by instead of H(p(z|h)) of ``next_state`` (e.g. the world model's
        entropy head, or an ensemble's disagreement); ``novelty_fn`` (same signature): the novelty
        term, required when ``plan_novelty_weight`` > 0; ``continue_head`` (``feat -> dist`` with
        ``.mean()``): the world model's continue head, required with ``plan_continue_weight``; ``step_in_episode`` (0 on the first step) and
        ``time_limit`` in policy steps; ``is_first``: the episode's first step. A replan happens
        on ``is_first``, when the plan is used up, every step with ``plan_mpc``, and otherwise when
        the meta-head's draw says so. Call :meth:`record` once before the next ``act``.
        """
        if self._pending is not None:
            raise RuntimeError("Planner.act called twice without Planner.record(reward, done) in between")
        if is_first:
            self._start_episode()
        feat = rssm.get_feat(post)
        in_plan = self.plan_active and self.plan_pos < self.horizon
        forced = is_first or not in_plan
        transition: dict[str, Any] = {}
        if self.mpc:
            replan_prob, signal = 1.0, True
        else:
            if prior is None:
                raise ValueError(
                    "Planner.act needs the prior state of this step (rssm.obs_step's second output) "
                    "for the meta-head's entropy term"
                )
            if greedy_action is None:
                greedy_action = actor(feat).mode()
            obs = meta.meta_observation(
                embed,
                feat,
                step_in_episode / max(1, time_limit),
                greedy_action,
                self.plan_pos / self.horizon if in_plan else 0.0,
                in_plan,
                self.plan_final_feat if in_plan else self._no_plan_feat,
            )
            dist = self.head.policy(obs)
            index = dist.sample()
            entropy = rssm.get_dist(prior).entropy().reshape(-1)[:1].float()
            index_f, log_prob, prior_entropy = torch.cat(
                [index.float().reshape(1), dist.log_prob(index).reshape(1), entropy]
            ).tolist()  # the one sync
            index_i = int(index_f)
            replan_prob = replan_probability(index_i, self.quant)
            signal = bool(replan_draw(replan_prob, torch.rand(()).item()))
            transition = dict(obs=obs, action=index_i, log_prob=log_prob, entropy=prior_entropy)
        replan = forced or signal
        if replan:
            if self.plan_active:
                self._episode["lengths"].append(self.plan_pos)
            self._latency.start()
            result = self.rollout(rssm, reward_head, actor, post, entropy_fn, novelty_fn, continue_head)
            self._latency.stop()
            self.plan_actions.copy_(result.plan_actions)
            self.plan_final_feat.copy_(result.final_feat.reshape(1, -1))
            self._summary_sum += result.summary
            self._summary_count += 1
            self.plan_pos, self.plan_active = 0, True
            self._episode["replans"] += 1
            self._episode["forced"] += int(forced)
        self._episode["probs"].append(float(replan_prob))
        action = self.plan_actions[self.plan_pos : self.plan_pos + 1].clone()
        self.plan_pos += 1
        # The paper's `implemented` flag: whether the meta-head sent a replan signal. A forced
        # replan (episode start, plan used up) happens whatever it chose: that step is stored
        # with `forced` so that PPO leaves it out of the policy loss.
        transition["implemented"], transition["forced"] = signal, forced
        self._pending = transition
        return action

    def record(self, reward: float, done: bool) -> None:
        """The env's answer to the last :meth:`act`: its reward and whether the episode ended."""
        if self._pending is None:
            raise RuntimeError("Planner.record called without a preceding Planner.act")
        transition, self._pending = self._pending, None
        if self.buffer is not None:
            self.buffer.add(
                transition["obs"],
                transition["action"],
                transition["log_prob"],
                transition["implemented"],
                transition["forced"],
                transition["entropy"],
                float(reward),
                bool(done),
            )
        if done:
            self._end_episode()

    # ------------------------------------------------------------------ episodes

    @staticmethod
    def _new_episode() -> dict[str, Any]:
        return {"probs": [], "replans": 0, "forced": 0, "lengths": []}

    def _start_episode(self) -> None:
        """An episode starts: close the previous one if no ``done`` did (cut the meta rewards)."""
        if self._episode["probs"]:
            if self.buffer is not None:
                self.buffer.end_episode()
            self._end_episode()
        self.plan_active, self.plan_pos = False, 0

    def _end_episode(self) -> None:
        episode = self._episode
        if self.plan_active:
            episode["lengths"].append(self.plan_pos)
        self.plan_active, self.plan_pos = False, 0
        if episode["probs"]:
            mean, std, peak = _stats(episode["probs"])
            length_mean, length_std, length_max = _stats(episode["lengths"] or [0])
            self._finished_episode = {
                "plan_replan_prob_mean": mean,
                "plan_replan_prob_std": std,
                "plan_replan_prob_max": peak,
                "plan_replans": float(episode["replans"]),
                "plan_forced_replans": float(episode["forced"]),
                "plan_replan_rate": episode["replans"] / len(episode["probs"]),
                "plan_length_mean": length_mean,
                "plan_length_std": length_std,
                "plan_length_max": float(length_max),
            }
        self._episode = self._new_episode()

    def episode_metrics(self) -> dict[str, float]:
        """Per-episode planner metrics of the episode that just ended (then cleared; {} if none):
        mean/std/max of the sampled replan probability p^2 over its steps, the number of replans
        (executed, forced ones included) and of forced ones, the replan rate, and the mean, std
        (population) and max number of a plan's actions executed before it was replaced (or the
        episode ended)."""
        out, self._finished_episode = self._finished_episode, None
        return out or {}

    # ------------------------------------------------------------------ training

    def maybe_train(self, env_steps: int, should_stop: Callable[[], bool] | None = None) -> dict[str, float]:
        """One PPO update of the meta-head when ``plan_train_every`` policy steps have passed since
        the last one and ``buffer_minimum`` transitions have a meta reward -> metrics, else {}.
        ``should_stop()`` is asked between PPO epochs (a stop request cuts the update short)."""
        if self.mpc:
            return {}
        c = self.cfg
        if self._last_train is not None and env_steps - self._last_train < c["plan_train_every"]:
            return {}
        if self.buffer.num_ready < max(1, c["buffer_minimum"]):
            return {}
        start = time.perf_counter()
        window = self.buffer.update_window(c["plan_update_size"], self._trained_until)
        metrics = meta.train_meta_head(
            self.head,
            self.buffer,
            window,
            c["gamma"],
            c["lmbda"],
            c["num_epochs"],
            c["sub_batch_size"],
            c["clip_epsilon"],
            c["entropy_eps"],
            should_stop=should_stop,
            target_kl=c["meta_target_kl"] or None,
            max_grad_norm=c["meta_max_grad_norm"] or None,
            advantage=c["meta_advantage"],
            kl_overshoot=c["meta_kl_overshoot"],
            kl_states=c["meta_kl_states"],
        )
        seconds = time.perf_counter() - start  # ppo_update ends with a host sync
        self._last_train, self._trained_until = env_steps, window[1]
        self.updates += 1
        self._ppo_seconds.append(seconds)
        self._ppo_metrics.append(metrics)
        out = {f"meta_{k}": v for k, v in metrics.items()}
        out["plan_ppo_seconds"] = seconds
        return out

    # ------------------------------------------------------------------ logging

    def log_metrics(self) -> dict[str, float]:
        """Scalars since the last call (then reset): median/mean planning-call latency and the
        number of calls, median PPO update seconds, mean meta losses, and the chosen plan's score,
        mean entropy and mean reward next to the same averaged over all candidates (and the
        novelty's, when ``plan_novelty_weight`` > 0)."""
        out: dict[str, float] = {}
        seconds = self._latency.take()
        if seconds:
            out.update(
                plan_latency_median=statistics.median(seconds),
                plan_latency_mean=sum(seconds) / len(seconds),
                plan_calls=float(len(seconds)),
            )
        if self._summary_count:
            values = (self._summary_sum / self._summary_count).tolist()
            skip = () if self.rollout.novelty_weight else candidates.NOVELTY_SUMMARY_NAMES
            out.update({f"plan_{name}": v for name, v in zip(candidates.SUMMARY_NAMES, values) if name not in skip})
            self._summary_sum.zero_()
            self._summary_count = 0
        if self._ppo_seconds:
            out["plan_ppo_seconds"] = statistics.median(self._ppo_seconds)
            out["plan_ppo_updates"] = float(len(self._ppo_seconds))
            for key in (
                "policy_loss",
                "value_loss",
                "entropy",
                "approx_kl",
                "clip_fraction",
                "reward_mean",
                "explained_variance",
                "value_target_mean",
                "value_target_std",
                "policy_fraction",
                "return_norm_mean",
                "return_norm_std",
                "entropy_final",
                "approx_kl_final",
                "policy_steps",
                "kl_stopped",
                "kl_move",
                "step_fraction",
            ):
                values = [m[key] for m in self._ppo_metrics if key in m and not math.isnan(m[key])]
                if values:
                    out[f"meta_{key}"] = sum(values) / len(values)
            # the extremes over the window's updates: one collapsing update is invisible in a mean
            finals = [
                m["approx_kl_final"] for m in self._ppo_metrics if not math.isnan(m.get("approx_kl_final", math.nan))
            ]
            if finals:
                out["meta_approx_kl_final_max"] = max(finals)
            moves = [m["kl_move"] for m in self._ppo_metrics if not math.isnan(m.get("kl_move", math.nan))]
            if moves:
                out["meta_kl_move_max"] = max(moves)
            entropies = [
                m["entropy_final"] for m in self._ppo_metrics if not math.isnan(m.get("entropy_final", math.nan))
            ]
            if entropies:
                out["meta_entropy_final_min"] = min(entropies)
            self._ppo_seconds, self._ppo_metrics = [], []
        if self.buffer is not None:
            out["plan_buffer_ready"] = float(self.buffer.num_ready)
        return out

    # ------------------------------------------------------------------ checkpoints

    def state_dict(self, full_buffer: bool = False) -> dict[str, Any]:
        """Meta-head, its optimisers, its buffer, the current plan, counters and episode stats.

        The buffer part holds the transitions later PPO updates can still read: the newest
        max(plan_update_size, plan_train_every + seq_length, buffer_minimum) + seq_length + 1 (the
        next update's window reaches back to the last one's stop; all stored ones when
        plan_update_size is 0 or ``full_buffer``), so that a dmc_vision checkpoint carries ~25 MB
        instead of up to 1.5 GB. Resuming from it trains exactly as the uninterrupted run would.
        """
        state: dict[str, Any] = {
            "sizes": {
                "feat_dim": self.feat_dim,
                "embed_dim": self.embed_dim,
                "action_dim": self.action_dim,
                "plan_max_horizon": self.horizon,
                "plan_mpc": self.mpc,
            },
            "plan": {
                "actions": self.plan_actions.cpu().clone(),
                "final_feat": self.plan_final_feat.cpu().clone(),
                "pos": self.plan_pos,
                "active": self.plan_active,
            },
            "counters": {"last_train": self._last_train, "updates": self.updates, "trained_until": self._trained_until},
            "episode": {k: (list(v) if isinstance(v, list) else v) for k, v in self._episode.items()},
        }
        if self.head is not None:
            state["meta_head"] = self.head.state_dict()
            state["meta_optimizers"] = self.head.optimizer_state()
            c = self.cfg
            keep = (
                None
                if full_buffer or c["plan_update_size"] == 0
                else (
                    max(c["plan_update_size"], c["plan_train_every"] + c["seq_length"], c["buffer_minimum"])
                    + c["seq_length"]
                    + 1
                )
            )
            state["buffer"] = self.buffer.state_dict(keep)
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`. A transition opened by ``act`` but never recorded is dropped."""
        mine = {
            "feat_dim": self.feat_dim,
            "embed_dim": self.embed_dim,
            "action_dim": self.action_dim,
            "plan_max_horizon": self.horizon,
            "plan_mpc": self.mpc,
        }
        if dict(state["sizes"]) != mine:
            raise ValueError(
                f"planner checkpoint was made with {dict(state['sizes'])}, this planner has {mine}; "
                f"resume with the run's own config"
            )
        plan = state["plan"]
        self.plan_actions.copy_(plan["actions"].to(self.device))
        self.plan_final_feat.copy_(plan["final_feat"].to(self.device))
        self.plan_pos, self.plan_active = int(plan["pos"]), bool(plan["active"])
        self._last_train = state["counters"]["last_train"]
        # checkpoints from before the key: the next update takes the newest plan_update_size, as then
        self._trained_until = state["counters"].get("trained_until")
        self.updates = int(state["counters"]["updates"])
        self._episode = {k: (list(v) if isinstance(v, list) else v) for k, v in state["episode"].items()}
        self._pending = None
        if self.head is not None:
            head_state = dict(state["meta_head"])
            if self.head.obs_norm is not None and not any(k.startswith("obs_norm.") for k in head_state):
                # a checkpoint from before meta_obs_norm (or from a run with it off): the statistics
                # start from the stored transitions at the next update, as in a fresh run
                print(
                    "planner: the checkpoint's meta-head has no observation statistics; they start "
                    "from the stored transitions at the next PPO update",
                    file=sys.stderr,
                )
                head_state.update({f"obs_norm.{k}": v for k, v in self.head.obs_norm.state_dict().items()})
            elif self.head.obs_norm is None:
                head_state = {k: v for k, v in head_state.items() if not k.startswith("obs_norm.")}
            self.head.load_state_dict(head_state)
            self.head.load_optimizer_state(state["meta_optimizers"])
            self.buffer.load_state_dict(state["buffer"])
