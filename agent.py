"""The Dreamer agent: world model, actor-critic, exploration and the planner, as one module.

``Dreamer(obs_space, action_space, config, device)``: ``observe`` filters a real step, ``act`` or ``plan``
chooses the action, ``update`` learns from a replayed batch. :func:`fit_to_env` fits the keys left at
their defaults to a task before the agent is built; :func:`check_observation_keys` says in one line
when the encoder's regexes select nothing.
"""

from __future__ import annotations

import warnings
from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

import configuration
import exploration
import models
import networks
import planner as planner_lib
from planner import precision as planner_precision


def maybe_compile(fn, enabled: bool, name: str, device: torch.device):
    """``torch.compile(fn)`` that falls back to eager, with a warning, if compiling fails.

    Only on CUDA: on the 2-core CPU machines here, inductor had not finished compiling the
    dmc_vision update (the 64-step RSSM scan unrolls) after 15 minutes, so CPU runs stay eager.
    """
    if not enabled:
        return fn
    if device.type != "cuda":
        warnings.warn(
            f"compile: True is ignored on {device.type}: compiling the update takes longer than "
            f"it saves there; the update runs eagerly (set --compile False to silence this)"
        )
        return fn
    if not hasattr(torch, "compile"):
        warnings.warn(f"torch.compile is unavailable; {name} runs eagerly")
        return fn
    compiled = torch.compile(fn)
    state = {"fn": compiled}

    def call(*args, **kwargs):
        try:
            return state["fn"](*args, **kwargs)
        except Exception as error:  # compilation is an optimisation; never a reason to stop
            if state["fn"] is fn:
                raise
            warnings.warn(f"torch.compile failed for {name} ({type(error).__name__}: {error}); running eagerly")
            state["fn"] = fn
            return fn(*args, **kwargs)

    return call


def check_observation_keys(obs_shapes: Mapping[str, tuple], config) -> None:
    """Fail with one line when the encoder's regexes select none of the task's observations."""
    cnn, mlp = networks.select_keys(obs_shapes, config.encoder.cnn_keys, config.encoder.mlp_keys)
    if cnn or mlp:
        return
    shown = ", ".join(f"{k} {list(v)}" for k, v in obs_shapes.items())
    images = [k for k, v in obs_shapes.items() if len(v) == 3]
    vectors = [k for k, v in obs_shapes.items() if len(v) <= 1]
    fixes = []
    if vectors:
        fixes.append(f"--encoder.mlp_keys '{'|'.join(vectors)}' --decoder.mlp_keys '{'|'.join(vectors)}'")
    if images:
        fixes.append(f"--encoder.cnn_keys '{'|'.join(images)}' --decoder.cnn_keys '{'|'.join(images)}'")
    raise configuration.ConfigError(
        f"task {config.task} observes {shown}, and no encoder regex selects any of them (encoder.cnn_keys "
        f"'{config.encoder.cnn_keys}' takes [H, W, C] images, encoder.mlp_keys '{config.encoder.mlp_keys}' vectors); "
        f"set {' or '.join(fixes) or 'the regexes'}"
    )


def fit_to_env(config, obs_shapes: Mapping[str, tuple], discrete: bool) -> tuple[configuration.Config, list[str]]:
    """Keys left at their defaults that cannot fit the task -> ``(config, one line per change)``.

    * The encoder's and decoder's regexes, when they select none of the task's observations and no
      block or flag set them: DreamerV3's own default, every key (``.*``) routed by its rank
      (``[H, W, C]`` images to the CNN, vectors to the MLP).
    * ``actor.dist`` and ``actor.std`` at their defaults (a Gaussian) on a task with discrete actions:
      the one-hot actor.

    Set explicitly, a key is never changed: a regex that selects nothing, or a Gaussian on discrete
    actions, stays the clear error it is."""
    defaults = configuration.load_config([], [])
    data, lines = config.to_dict(), []
    regexes = [(part, key) for part in ("encoder", "decoder") for key in ("cnn_keys", "mlp_keys")]
    cnn, mlp = networks.select_keys(obs_shapes, config.encoder.cnn_keys, config.encoder.mlp_keys)
    if not cnn and not mlp and all(config[p][k] == defaults[p][k] for p, k in regexes):
        cnn, mlp = networks.select_keys(obs_shapes, ".*", ".*")
        if cnn or mlp:
            for part, key in regexes:
                data[part][key] = ".*"
            routed = "; ".join(
                f"{', '.join(keys)} -> {net}" for keys, net in ((list(cnn), "CNN"), (list(mlp), "MLP")) if keys
            )
            lines.append(
                f"no encoder regex selects any of {config.task}'s observations: every key routed by its rank, as "
                f"DreamerV3 does ({routed}); --encoder.cnn_keys/mlp_keys and --decoder.cnn_keys/mlp_keys choose"
            )
    if discrete and (config.actor.dist, config.actor.std) == (defaults.actor.dist, defaults.actor.std) == (
        "normal",
        "learned",
    ):
        data["actor"]["dist"], data["actor"]["std"] = "onehot", "none"
        lines.append(f"{config.task} has discrete actions: the one-hot actor (actor.dist onehot, actor.std none)")
    return configuration.Config(data), lines


def check_agent_config(config, discrete: bool) -> None:
    """The agent's own config checks, with the fix in the message: the actor's distribution against
    the task's actions (``discrete``), and the planner's entropy and novelty sources."""
    if discrete != (config.actor.dist == "onehot"):
        kind = "discrete" if discrete else "continuous"
        raise configuration.ConfigError(
            f"actor.dist '{config.actor.dist}' does not fit the task's {kind} actions; "
            f"use {'--actor.dist onehot --actor.std none' if discrete else '--actor.dist normal --actor.std learned'}"
        )
    if config.plan_entropy_source not in ("prior", "head", "disagreement"):
        raise configuration.ConfigError(
            f"plan_entropy_source must be prior, head or disagreement, got '{config.plan_entropy_source}'"
        )
    if config.plan_entropy_source == "disagreement" and config.plan_novelty_weight > 0:
        raise configuration.ConfigError(
            "plan_novelty_weight > 0 with plan_entropy_source disagreement scores the "
            "ensemble's disagreement twice; use plan_entropy_source prior (or head) with "
            "plan_novelty_weight, or plan_novelty_weight 0 and plan_entropy_weight"
        )


class Dreamer(nn.Module):
    """World model, actor-critic, exploration and planner: ``observe`` filters a real step, ``act`` or
    ``plan`` chooses the action, ``update`` learns from a replayed batch."""

    def __init__(self, obs_space, action_space, config, device: torch.device):
        super().__init__()
        self.obs_shapes = {k: tuple(v.shape) for k, v in obs_space.spaces.items()}
        self.action_dim = int(action_space.shape[0])
        self.discrete = bool(getattr(action_space, "discrete", False))
        check_agent_config(config, self.discrete)
        needs_disagreement = config.use_plan and (
            config.plan_entropy_source == "disagreement" or config.plan_novelty_weight > 0
        )
        check_observation_keys(self.obs_shapes, config)
        self.device = device
        self.world_model = models.WorldModel(self.obs_shapes, self.action_dim, config)
        self.behavior = models.ImagBehavior(self.world_model.rssm.feat_dim, self.action_dim, config)
        # Plan2Explore is a module (ensemble, exploration actor-critic): in the state_dict as `explorer.*`.
        self.explorer = exploration.make(config, action_space, self.world_model, self.behavior)
        # The planner's disagreement: Plan2Explore's ensemble when there is one, else an ensemble of
        # its own trained the same way (`novelty.*` in the state_dict); None when nothing reads it.
        self.novelty = (
            exploration.NoveltyEnsemble(self.world_model, self.action_dim, config)
            if needs_disagreement and not isinstance(self.explorer, exploration.Plan2Explore)
            else None
        )
        self.to(device)
        self._eval_state_mean = config.eval_state_mean
        # cpu_precision auto: resolved below, once the modules exist (a timed update where bf16 is native)
        self.cpu_precision = 32 if config.cpu_precision == "auto" else int(config.cpu_precision)
        self.cpu_precision_reason = f"{'bf16' if self.cpu_precision == 16 else 'fp32'} (set)"
        self._amp = lambda: models.autocast(device, config.precision, self.cpu_precision)
        self._wm_loss = maybe_compile(self.world_model.loss, config.compile, "the world-model loss", device)
        self._ac_loss = maybe_compile(self.behavior.loss, config.compile, "the actor-critic loss", device)
        self._expl_ac_loss = (
            maybe_compile(self.explorer.behavior.loss, config.compile, "the exploration actor-critic loss", device)
            if isinstance(self.explorer, exploration.Plan2Explore)
            else None
        )
        self._entropy_fn = {"prior": None, "head": self._head_entropy, "disagreement": self._disagreement}[
            config.plan_entropy_source
        ]
        self._novelty_fn = self._disagreement if needs_disagreement and config.plan_novelty_weight > 0 else None
        make_planner = lambda: planner_lib.Planner(
            config, self.world_model.rssm.feat_dim, self.world_model.encoder.out_dim, self.action_dim, device
        )
        self.planner = make_planner() if config.use_plan else None
        self.eval_planner = make_planner() if config.use_plan and config.eval_plan else None
        # plan_precision auto: (16 or 32, why), measured on this machine and model; None otherwise
        self.plan_precision = (
            self._choose_plan_precision() if self.planner and config.plan_precision == "auto" else None
        )
        if device.type == "cpu" and config.cpu_precision == "auto":
            self.cpu_precision, self.cpu_precision_reason = planner_precision.choose_update(
                lambda precision: self._time_update(precision, config.batch_size, config.batch_length), device
            )

    def _time_update(self, precision: int, batch_size: int, batch_length: int) -> float:
        """Seconds of one world-model and actor-critic forward and backward on a blank batch
        ``[batch_size, batch_length]`` at CPU precision ``precision`` (median of 2 after a warm-up).
        No optimiser steps; gradients and the RNG state are restored, so a seeded run trains as if
        this had not run."""
        batch = {
            key: np.zeros((batch_size, batch_length, *shape), np.uint8 if len(shape) == 3 else np.float32)
            for key, shape in self.obs_shapes.items()
        }
        batch.update(
            action=np.zeros((batch_size, batch_length, self.action_dim), np.float32),
            reward=np.zeros((batch_size, batch_length), np.float32),
            is_first=np.zeros((batch_size, batch_length), np.float32),
            is_terminal=np.zeros((batch_size, batch_length), np.float32),
        )
        batch["is_first"][:, 0] = 1.0
        data = self.world_model.preprocess(self.to_tensors(batch))
        amp = lambda: models.autocast(self.device, 32, precision)
        rng = torch.get_rng_state()

        def call():
            with amp():
                model_loss, post, _ = self.world_model.loss(data)
            model_loss.backward()
            with amp():
                actor_loss, critic_loss, _ = self.behavior.loss(
                    self.world_model, {k: v.detach() for k, v in post.items()}
                )
            (actor_loss + critic_loss).backward()
            self.zero_grad(set_to_none=True)

        try:
            return planner_precision.median_seconds(call, repeats=2)
        finally:
            self.zero_grad(set_to_none=True)
            torch.set_rng_state(rng)

    @torch.no_grad()
    def _choose_plan_precision(self) -> tuple[int, str]:
        """Time the planning call from a posterior of a blank observation in bf16 and fp32 (where the
        hardware has native bf16) and set every planner to the choice (planner/precision.py)."""
        wm = self.world_model
        start, _ = wm.rssm.obs_step(
            wm.rssm.initial(1),
            torch.zeros(1, self.action_dim, device=self.device),
            torch.zeros(1, wm.encoder.out_dim, device=self.device),
            torch.ones(1, device=self.device),
        )
        rollout = self.planner.rollout
        call = lambda: rollout(
            wm.rssm, wm.heads["reward"], self.behavior.actor, start, self._entropy_fn, self._novelty_fn
        )
        choice = planner_precision.choose(rollout, call, self.device)
        if self.eval_planner is not None:
            self.eval_planner.rollout.precision = choice[0]
        return choice

    def disagreement_model(self) -> exploration.NoveltyEnsemble | None:
        """The ensemble the planner's disagreement comes from (Plan2Explore's, or the agent's own)."""
        return self.explorer if isinstance(self.explorer, exploration.Plan2Explore) else self.novelty

    def _head_entropy(self, state, action, next_state) -> torch.Tensor:
        """A step's score: the entropy head's predicted information gain of ``next_state`` ``[N]`` -> ``[N]``."""
        return self.world_model.heads["entropy"](next_state["deter"]).mode().reshape(-1)

    def _disagreement(self, state, action, next_state) -> torch.Tensor:
        """A step's score: the ensemble's disagreement about its ``disag_target`` ``disag_offset``
        steps after ``state`` (with ``action [N, A]``, the action taken there, when
        ``disag_action_cond``), i.e. about where the step leads, as Plan2Explore rewards it
        (``disag_log``; without ``expl_intr_scale``) -> ``[N]``."""
        return self.disagreement_model().novelty(self.world_model.rssm.get_feat(state), action).reshape(-1)

    def plan(
        self, planner, post, prior, embed, step_in_episode: int, time_limit: int, explore: bool = False
    ) -> torch.Tensor:
        """The planner's action for this step (it keeps its plan or replans) -> ``[1, A]``. The
        candidates come from the task actor, or from Plan2Explore's actor when ``explore`` (the
        schedule's exploration phase) and expl_behavior is plan2explore."""
        wm = self.world_model
        actor = (
            self.explorer.behavior.actor
            if explore and isinstance(self.explorer, exploration.Plan2Explore)
            else self.behavior.actor
        )
        return planner.act(
            wm.rssm,
            wm.heads["reward"],
            actor,
            post=post,
            prior=prior,
            embed=embed,
            step_in_episode=step_in_episode,
            time_limit=time_limit,
            is_first=step_in_episode == 0,
            entropy_fn=self._entropy_fn,
            novelty_fn=self._novelty_fn,
            continue_head=wm.heads["cont"],
        )

    def to_tensors(self, arrays: Mapping[str, np.ndarray]) -> dict[str, torch.Tensor]:
        return {k: torch.as_tensor(np.asarray(v), device=self.device) for k, v in arrays.items()}

    @torch.no_grad()
    def observe(self, obs: Mapping[str, np.ndarray], state, is_first: bool):
        """Filter one real observation -> ``(posterior [1], prior [1], embed [1, E])``.

        ``state`` is ``(posterior, executed action [1, A])`` from the last step, or None.
        """
        data = self.world_model.preprocess(self.to_tensors({k: obs[k][None] for k in self.obs_shapes}))
        embed = self.world_model.encoder(data)
        if state is None:
            latent = self.world_model.rssm.initial(1)
            prev_action = torch.zeros(1, self.action_dim, device=self.device)
        else:
            latent, prev_action = state
        first = torch.full((1,), float(is_first or state is None), device=self.device)
        post, prior = self.world_model.rssm.obs_step(latent, prev_action, embed, first)
        if self._eval_state_mean and not self.training:
            post = dict(post, stoch=self.world_model.rssm.get_dist(post).mean())
        return post, prior, embed

    @torch.no_grad()
    def act(self, post, mode: str) -> torch.Tensor:
        """``mode``: ``explore`` (the exploration behaviour), ``sample`` (the task actor) or
        ``greedy`` (the actor's mode, for evaluation) -> action ``[1, A]``."""
        feat = self.world_model.rssm.get_feat(post)
        if mode == "explore":
            return self.explorer.act(feat)
        policy = self.behavior.actor(feat)
        return policy.sample() if mode == "sample" else policy.mode()

    def update(self, batch: Mapping[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """One world-model step, then one actor-critic step from its posteriors (and, for
        Plan2Explore, one ensemble and one exploration actor-critic step: ``expl_*`` metrics; for
        the planner's own disagreement ensemble, one step of it: ``novelty_*`` metrics)."""
        data, post, metrics = self.update_world_model(batch)
        metrics.update(self.behavior.train_step(self.world_model, post, self._ac_loss, self._amp))
        metrics.update(self.explorer.update(self.world_model, post, data, self._expl_ac_loss, self._amp))
        if self.novelty is not None:
            metrics.update(self.novelty.update(self.world_model, post, data, amp=self._amp))
        # clip_and_step skipped every optimiser step whose gradient norm was not finite; the loop
        # counts such updates (nonfinite_updates) and stops after max_nonfinite_updates in a row.
        norms = [v for k, v in metrics.items() if k.endswith("grad_norm")]
        metrics["nonfinite"] = ~torch.isfinite(torch.stack(norms)).all()
        return metrics

    def update_world_model(self, batch: Mapping[str, np.ndarray]) -> tuple[dict, dict, dict]:
        """The world model's step of :meth:`update` alone -> ``(preprocessed batch, posterior
        states [B, T] detached, metrics)`` (for scripts/offline_wm.py, which trains nothing else)."""
        data = self.world_model.preprocess(self.to_tensors(batch))
        post, metrics = self.world_model.train_step(data, self._wm_loss, self._amp)
        return data, post, metrics

    def planner_state(self) -> dict[str, Any] | None:
        return self.planner.state_dict() if self.planner is not None else None

    def load_planner_state(self, state: Mapping[str, Any] | None) -> None:
        if self.planner is not None and state is not None:
            self.planner.load_state_dict(state)

    def _optimizers(self) -> dict[str, torch.optim.Optimizer]:
        optimizers = {
            "model": self.world_model.optimizer,
            "actor": self.behavior.actor_opt,
            "critic": self.behavior.critic_opt,
        }
        if isinstance(self.explorer, exploration.Plan2Explore):
            optimizers.update(
                expl_ensemble=self.explorer.optimizer,
                expl_actor=self.explorer.behavior.actor_opt,
                expl_critic=self.explorer.behavior.critic_opt,
            )
        if self.novelty is not None:
            optimizers["novelty_ensemble"] = self.novelty.optimizer
        return optimizers

    def optimizer_state(self) -> dict[str, Any]:
        return {name: opt.state_dict() for name, opt in self._optimizers().items()}

    def load_optimizer_state(self, state: Mapping[str, Any]) -> None:
        for name, opt in self._optimizers().items():
            opt.load_state_dict(state[name])
