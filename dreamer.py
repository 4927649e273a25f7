"""Entry point and the Dreamer agent.

    python dreamer.py --configs dmc_vision --task dmc_walker_walk --logdir runs/walker

The loop, top to bottom: random prefill, then per policy step one env step, ``train_ratio``
scheduling of updates, evaluation every ``eval_every``, logging every ``log_every``, checkpoints
every ``checkpoint_every`` and on exit. Rerunning on the same logdir resumes.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import pathlib
import re
import signal
import sys
import time
import warnings
from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

import exploration
import models
import networks
import planner as planner_lib
from planner import precision as planner_precision
import replay as replay_lib
import tools
import visualize

CHECKPOINT = "checkpoint.pt"


# --------------------------------------------------------------------------- schedule


@dataclasses.dataclass(frozen=True)
class Schedule:
    """Every count in policy steps: the config's [frames] keys divided by action_repeat, once."""

    total_steps: int
    eval_every: int
    log_every: int
    checkpoint_every: int
    time_limit: int
    expl_until: int
    prefill: int
    updates_per_step: float   # train_ratio / (batch_size * batch_length)
    video_every: int = 0      # 0 = no videos (visualize.py)

    def explores(self, step: int) -> bool:
        """Whether policy step ``step`` acts with ``expl_behavior`` (else the task actor): before
        ``expl_until``, or always when it is 0."""
        return self.expl_until == 0 or step < self.expl_until

    @classmethod
    def from_config(cls, config) -> "Schedule":
        repeat = config.action_repeat
        steps = lambda frames: max(1, int(frames) // repeat)
        return cls(total_steps=steps(config.steps), eval_every=steps(config.eval_every),
                   log_every=steps(config.log_every), checkpoint_every=steps(config.checkpoint_every),
                   time_limit=steps(config.time_limit), expl_until=int(config.expl_until) // repeat,
                   prefill=int(config.prefill),
                   updates_per_step=config.train_ratio / (config.batch_size * config.batch_length),
                   video_every=int(config.video_every) // repeat)


# --------------------------------------------------------------------------- agent


def maybe_compile(fn, enabled: bool, name: str, device: torch.device):
    """``torch.compile(fn)`` that falls back to eager, with a warning, if compiling fails.

    Only on CUDA: on the 2-core CPU machines here, inductor had not finished compiling the
    dmc_vision update (the 64-step RSSM scan unrolls) after 15 minutes, so CPU runs stay eager.
    """
    if not enabled:
        return fn
    if device.type != "cuda":
        warnings.warn(f"compile: True is ignored on {device.type}: compiling the update takes longer than "
                      f"it saves there; the update runs eagerly (set --compile False to silence this)")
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
    raise tools.ConfigError(
        f"task {config.task} observes {shown}, and no encoder regex selects any of them (encoder.cnn_keys "
        f"'{config.encoder.cnn_keys}' takes [H, W, C] images, encoder.mlp_keys '{config.encoder.mlp_keys}' vectors); "
        f"set {' or '.join(fixes) or 'the regexes'}")


def fit_to_env(config, obs_shapes: Mapping[str, tuple], discrete: bool) -> tuple[tools.Config, list[str]]:
    """Keys left at their defaults that cannot fit the task -> ``(config, one line per change)``.

    * The encoder's and decoder's regexes, when they select none of the task's observations and no
      block or flag set them: DreamerV3's own default, every key (``.*``) routed by its rank
      (``[H, W, C]`` images to the CNN, vectors to the MLP).
    * ``actor.dist`` and ``actor.std`` at their defaults (a Gaussian) on a task with discrete actions:
      the one-hot actor.

    Set explicitly, a key is never changed: a regex that selects nothing, or a Gaussian on discrete
    actions, stays the clear error it is."""
    defaults = tools.load_config([], [])
    data, lines = config.to_dict(), []
    regexes = [(part, key) for part in ("encoder", "decoder") for key in ("cnn_keys", "mlp_keys")]
    cnn, mlp = networks.select_keys(obs_shapes, config.encoder.cnn_keys, config.encoder.mlp_keys)
    if not cnn and not mlp and all(config[p][k] == defaults[p][k] for p, k in regexes):
        cnn, mlp = networks.select_keys(obs_shapes, ".*", ".*")
        if cnn or mlp:
            for part, key in regexes:
                data[part][key] = ".*"
            routed = "; ".join(f"{', '.join(keys)} -> {net}" for keys, net in ((list(cnn), "CNN"), (list(mlp), "MLP")) if keys)
            lines.append(f"no encoder regex selects any of {config.task}'s observations: every key routed by its rank, as "
                         f"DreamerV3 does ({routed}); --encoder.cnn_keys/mlp_keys and --decoder.cnn_keys/mlp_keys choose")
    if discrete and (config.actor.dist, config.actor.std) == (defaults.actor.dist, defaults.actor.std) == ("normal", "learned"):
        data["actor"]["dist"], data["actor"]["std"] = "onehot", "none"
        lines.append(f"{config.task} has discrete actions: the one-hot actor (actor.dist onehot, actor.std none)")
    return tools.Config(data), lines


class Dreamer(nn.Module):
    """World model, actor-critic, exploration and planner: ``observe`` filters a real step, ``act`` or
    ``plan`` chooses the action, ``update`` learns from a replayed batch."""

    def __init__(self, obs_space, action_space, config, device: torch.device):
        super().__init__()
        self.obs_shapes = {k: tuple(v.shape) for k, v in obs_space.spaces.items()}
        self.action_dim = int(action_space.shape[0])
        self.discrete = bool(getattr(action_space, "discrete", False))
        if self.discrete != (config.actor.dist == "onehot"):
            kind = "discrete" if self.discrete else "continuous"
            raise tools.ConfigError(f"actor.dist '{config.actor.dist}' does not fit the task's {kind} actions; "
                                    f"use {'--actor.dist onehot --actor.std none' if self.discrete else '--actor.dist normal --actor.std learned'}")
        # With use_plan, plan2explore's actor proposes the planner's candidates (the plan_p2e block).
        if config.plan_entropy_source not in ("prior", "head", "disagreement"):
            raise tools.ConfigError(f"plan_entropy_source must be prior, head or disagreement, got "
                                    f"'{config.plan_entropy_source}'")
        if config.plan_entropy_source == "disagreement" and config.plan_novelty_weight > 0:
            raise tools.ConfigError("plan_novelty_weight > 0 with plan_entropy_source disagreement scores the "
                                    "ensemble's disagreement twice; use plan_entropy_source prior (or head) with "
                                    "plan_novelty_weight, or plan_novelty_weight 0 and plan_entropy_weight")
        needs_disagreement = config.use_plan and (config.plan_entropy_source == "disagreement"
                                                  or config.plan_novelty_weight > 0)
        check_observation_keys(self.obs_shapes, config)
        self.device = device
        self.world_model = models.WorldModel(self.obs_shapes, self.action_dim, config)
        self.behavior = models.ImagBehavior(self.world_model.rssm.feat_dim, self.action_dim, config)
        # Plan2Explore is a module (ensemble, exploration actor-critic): in the state_dict as `explorer.*`.
        self.explorer = exploration.make(config, action_space, self.world_model, self.behavior)
        # The planner's disagreement: Plan2Explore's ensemble when there is one, else an ensemble of
        # its own trained the same way (`novelty.*` in the state_dict); None when nothing reads it.
        self.novelty = (exploration.NoveltyEnsemble(self.world_model, self.action_dim, config)
                        if needs_disagreement and not isinstance(self.explorer, exploration.Plan2Explore) else None)
        self.to(device)
        self._eval_state_mean = config.eval_state_mean
        # cpu_precision auto: resolved below, once the modules exist (a timed update where bf16 is native)
        self.cpu_precision = 32 if config.cpu_precision == "auto" else int(config.cpu_precision)
        self.cpu_precision_reason = f"{'bf16' if self.cpu_precision == 16 else 'fp32'} (set)"
        self._amp = lambda: models.autocast(device, config.precision, self.cpu_precision)
        self._wm_loss = maybe_compile(self.world_model.loss, config.compile, "the world-model loss", device)
        self._ac_loss = maybe_compile(self.behavior.loss, config.compile, "the actor-critic loss", device)
        self._expl_ac_loss = (maybe_compile(self.explorer.behavior.loss, config.compile,
                                            "the exploration actor-critic loss", device)
                              if isinstance(self.explorer, exploration.Plan2Explore) else None)
        self._entropy_fn = {"prior": None, "head": self._head_entropy,
                            "disagreement": self._disagreement}[config.plan_entropy_source]
        self._novelty_fn = self._disagreement if needs_disagreement and config.plan_novelty_weight > 0 else None
        make_planner = lambda: planner_lib.Planner(config, self.world_model.rssm.feat_dim,
                                                   self.world_model.encoder.out_dim, self.action_dim, device)
        self.planner = make_planner() if config.use_plan else None
        self.eval_planner = make_planner() if config.use_plan and config.eval_plan else None
        # plan_precision auto: (16 or 32, why), measured on this machine and model; None otherwise
        self.plan_precision = self._choose_plan_precision() if self.planner and config.plan_precision == "auto" else None
        if device.type == "cpu" and config.cpu_precision == "auto":
            self.cpu_precision, self.cpu_precision_reason = planner_precision.choose_update(
                lambda precision: self._time_update(precision, config.batch_size, config.batch_length), device)

    def _time_update(self, precision: int, batch_size: int, batch_length: int) -> float:
        """Seconds of one world-model and actor-critic forward and backward on a blank batch
        ``[batch_size, batch_length]`` at CPU precision ``precision`` (median of 2 after a warm-up).
        No optimiser steps; gradients and the RNG state are restored, so a seeded run trains as if
        this had not run."""
        batch = {key: np.zeros((batch_size, batch_length, *shape), np.uint8 if len(shape) == 3 else np.float32)
                 for key, shape in self.obs_shapes.items()}
        batch.update(action=np.zeros((batch_size, batch_length, self.action_dim), np.float32),
                     reward=np.zeros((batch_size, batch_length), np.float32),
                     is_first=np.zeros((batch_size, batch_length), np.float32),
                     is_terminal=np.zeros((batch_size, batch_length), np.float32))
        batch["is_first"][:, 0] = 1.0
        data = self.world_model.preprocess(self.to_tensors(batch))
        amp = lambda: models.autocast(self.device, 32, precision)
        rng = torch.get_rng_state()

        def call():
            with amp():
                model_loss, post, _ = self.world_model.loss(data)
            model_loss.backward()
            with amp():
                actor_loss, critic_loss, _ = self.behavior.loss(self.world_model, {k: v.detach() for k, v in post.items()})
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
        start, _ = wm.rssm.obs_step(wm.rssm.initial(1), torch.zeros(1, self.action_dim, device=self.device),
                                    torch.zeros(1, wm.encoder.out_dim, device=self.device),
                                    torch.ones(1, device=self.device))
        rollout = self.planner.rollout
        call = lambda: rollout(wm.rssm, wm.heads["reward"], self.behavior.actor, start, self._entropy_fn,
                               self._novelty_fn)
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

    def plan(self, planner, post, prior, embed, step_in_episode: int, time_limit: int,
             explore: bool = False) -> torch.Tensor:
        """The planner's action for this step (it keeps its plan or replans) -> ``[1, A]``. The
        candidates come from the task actor, or from Plan2Explore's actor when ``explore`` (the
        schedule's exploration phase) and expl_behavior is plan2explore."""
        wm = self.world_model
        actor = (self.explorer.behavior.actor if explore and isinstance(self.explorer, exploration.Plan2Explore)
                 else self.behavior.actor)
        return planner.act(wm.rssm, wm.heads["reward"], actor, post=post, prior=prior, embed=embed,
                           step_in_episode=step_in_episode, time_limit=time_limit, is_first=step_in_episode == 0,
                           entropy_fn=self._entropy_fn, novelty_fn=self._novelty_fn)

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
        optimizers = {"model": self.world_model.optimizer, "actor": self.behavior.actor_opt,
                      "critic": self.behavior.critic_opt}
        if isinstance(self.explorer, exploration.Plan2Explore):
            optimizers.update(expl_ensemble=self.explorer.optimizer, expl_actor=self.explorer.behavior.actor_opt,
                              expl_critic=self.explorer.behavior.critic_opt)
        if self.novelty is not None:
            optimizers["novelty_ensemble"] = self.novelty.optimizer
        return optimizers

    def optimizer_state(self) -> dict[str, Any]:
        return {name: opt.state_dict() for name, opt in self._optimizers().items()}

    def load_optimizer_state(self, state: Mapping[str, Any]) -> None:
        for name, opt in self._optimizers().items():
            opt.load_state_dict(state[name])


# --------------------------------------------------------------------------- episodes


STEP_KEYS = ("action", "reward", "is_first", "is_last", "is_terminal")   # what a step stores beside its observation


def drop_stale_keys(episodes: list[dict[str, np.ndarray]], observation_space) -> list[dict[str, np.ndarray]]:
    """Episodes on disk without the observation keys the env no longer has (with one warning): a
    dmc_proprio run written before DMC stopped rendering unread pixels stored an ``image`` its resumed
    env does not produce, and the replay refuses steps whose keys differ."""
    keep = set(observation_space.spaces) | set(STEP_KEYS) | set(replay_lib.EPISODE_ONLY_KEYS)
    stale = sorted({k for episode in episodes for k in episode} - keep)
    if not stale:
        return episodes
    print(f"warning: the replay episodes on disk hold {', '.join(stale)}, which this env does not observe; "
          f"left out of the replay (the files keep them)", file=sys.stderr)
    return [{k: v for k, v in episode.items() if k in keep} for episode in episodes]


def empty_step(obs, action_dim: int) -> dict[str, np.ndarray]:
    return {**{k: np.asarray(v) for k, v in obs.items()}, "action": np.zeros(action_dim, np.float32),
            "reward": np.float32(0.0), "is_first": np.float32(1.0), "is_last": np.float32(0.0),
            "is_terminal": np.float32(0.0)}


def stack_episode(steps: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    episode = {k: np.stack([s[k] for s in steps]) for k in steps[0] if k != visualize.REPLAN_KEY}
    if any(visualize.REPLAN_KEY in s for s in steps):   # planning steps: 1 where the planner made a new plan
        episode[visualize.REPLAN_KEY] = np.array([s.get(visualize.REPLAN_KEY, 0.0) for s in steps], np.float32)
    return episode


def run_episodes(env, agent: Dreamer, episodes: int, seed: int, time_limit: int,
                 should_stop=lambda: False, frames: list | None = None,
                 actor_mode: str = "greedy") -> list[dict[str, float]] | None:
    """Evaluation: the actor's mode (``actor_mode`` "sample": its samples, base Dreamer's training
    policy; or, with ``eval_plan``, the planner with the training meta-head's
    weights on a planner of its own), no exploration, no training -> one summary per episode (return,
    length, the suite's own ``episode_log`` and the planner's episode metrics, each ``eval_``-prefixed),
    or None when ``should_stop()`` turned true (checked every step: the evaluation is abandoned).
    ``frames``: a list that receives the first episode's observations, for a video."""
    summaries = []
    planner = agent.eval_planner
    if planner is not None and planner.head is not None:  # plan_mpc has no meta-head
        planner.head.load_state_dict(agent.planner.head.state_dict())
    agent.eval()
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            state, done, total, length, info = None, False, 0.0, 0, {}
            while not done:
                if frames is not None and i == 0:
                    frames.append(obs)
                if should_stop():
                    return None
                post, prior, embed = agent.observe(obs, state, is_first=length == 0)
                if planner is not None:
                    action = agent.plan(planner, post, prior, embed, length, time_limit)
                else:
                    action = agent.act(post, actor_mode)
                obs, reward, terminated, truncated, info = env.step(action[0].cpu().numpy())
                done = terminated or truncated
                if planner is not None:
                    planner.record(reward, done)
                state = (post, action)
                total, length = total + reward, length + 1
            if frames is not None and i == 0:
                frames.append(obs)
            summary = {"eval_return": total, "eval_length": float(length)}
            summary.update({f"eval_{k}": float(v) for k, v in info.get("episode_log", {}).items()})
            if planner is not None:
                summary.update({f"eval_{k}": v for k, v in planner.episode_metrics().items()})
            summaries.append(summary)
    finally:
        agent.train()
    return summaries


# --------------------------------------------------------------------------- run


class StopFlag:
    """SIGINT/SIGTERM ask the loop to stop after the current step; a second SIGINT stops now."""

    def __init__(self):
        self.requested = False
        self._previous = {}

    def install(self) -> None:
        for signum in (signal.SIGTERM, signal.SIGINT):
            self._previous[signum] = signal.signal(signum, self._handle)

    def uninstall(self) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def _handle(self, signum, frame):
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True


def env_config(config, schedule: Schedule, render_image: bool | None = None,
               bsuite_csv_dir: pathlib.Path | None = None) -> dict[str, Any]:
    """The keys ``envs.make_env`` reads. ``render_image`` None: DMC renders its ``image`` only when
    the encoder or decoder selects it (a dmc_proprio run skips the ~60 ms a frame of software GL);
    True forces it (``scripts/evaluate.py --video`` of a proprio run). ``bsuite_csv_dir``: where a
    bsuite env writes bsuite's own CSV log (the training env's, ``<logdir>/bsuite``)."""
    if render_image is None:
        render_image = any(re.match(keys, "image") for keys in (config.encoder.cnn_keys, config.decoder.cnn_keys))
    return {"size": list(config.size), "action_repeat": config.action_repeat, "time_limit": schedule.time_limit,
            "camera": config.camera, "render_fast": config.render_fast, "render_image": bool(render_image),
            "proprio": config.encoder.mlp_keys != "$^" or config.decoder.mlp_keys != "$^",
            "crafter": config.crafter.to_dict(), "maze": config.maze.to_dict(),
            "bsuite_csv_dir": None if bsuite_csv_dir is None else str(bsuite_csv_dir)}


def previous_checkpoint(path: pathlib.Path) -> pathlib.Path:
    return path.with_name(path.stem + ".prev" + path.suffix)


def write_checkpoint(path: pathlib.Path, agent: Dreamer, counters: Mapping[str, Any],
                     sample_rng: np.random.Generator, env=None) -> bool:
    """Models, optimisers, counters, every RNG and the env's own state, written atomically; the
    one it replaces becomes ``<name>.prev.pt``. A model with a non-finite parameter is never
    written (the files on disk stay the last finite ones) -> False."""
    if not bool(torch.stack([torch.isfinite(p).all() for p in agent.parameters()]).all()):   # one sync
        print(f"warning: not writing {path}: the model has non-finite parameters; the checkpoints on disk are "
              f"the last finite ones", file=sys.stderr)
        return False
    env = getattr(env, "unwrapped", env)
    env_state = env.state_dict() if hasattr(env, "state_dict") else None
    tools.atomic_torch_save({"agent": agent.state_dict(), "optimizers": agent.optimizer_state(),
                             "planner": agent.planner_state(), "counters": dict(counters), "rng": tools.rng_state(),
                             "sample_rng": sample_rng.bit_generator.state, "env": env_state}, path,
                            keep_previous=previous_checkpoint(path))
    return True


def read_checkpoint(path: pathlib.Path, device) -> tuple[pathlib.Path, dict[str, Any]] | None:
    """The newest readable of ``path`` and its ``.prev`` copy -> ``(path used, contents)``, or None
    when neither exists; an unreadable one is passed over with a one-line warning."""
    errors = []
    for candidate in (path, previous_checkpoint(path)):
        if not candidate.exists():
            continue
        try:
            return candidate, torch.load(candidate, map_location=device, weights_only=False)
        except Exception as error:
            errors.append(f"{candidate.name}: {type(error).__name__}: {error}")
            print(f"warning: cannot read {candidate} ({type(error).__name__}); trying the previous checkpoint",
                  file=sys.stderr)
    if errors:
        raise tools.ConfigError(f"no readable checkpoint in {path.parent} ({'; '.join(errors)}); move them away "
                                f"to start the run over from its episodes")
    return None


def config_differences(previous: Mapping[str, Any] | None, config) -> list[str]:
    """``key: old -> new`` for every key whose value differs between two configs (run keys aside)."""
    if not previous:
        return []
    flatten = lambda d, pre="": {k2: v2 for k, v in d.items() for k2, v2 in (
        flatten(v, f"{pre}{k}.").items() if isinstance(v, Mapping) else [(f"{pre}{k}", v)])}
    old, new = flatten(previous), flatten(config.to_dict())
    ignored = {"logdir", "steps", "time_budget", "device", "eval_every", "log_every", "checkpoint_every",
               "video_every", "video_batch", "memory_warn_factor"}
    return [f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in sorted(set(old) | set(new))
            if k not in ignored and old.get(k) != new.get(k)]


def load_checkpoint(path: pathlib.Path, agent: Dreamer, counters: dict[str, Any],
                    sample_rng: np.random.Generator, env=None, previous_config: Mapping[str, Any] | None = None,
                    config=None) -> pathlib.Path | None:
    """Restore what :func:`write_checkpoint` wrote, in place (from ``.prev`` when the newest cannot
    be read) -> the file used, or None when there is none. ``previous_config`` (the logdir's
    config.yaml before this start) names the keys that differ when the checkpoint does not fit."""
    found = read_checkpoint(path, agent.device)
    if found is None:
        return None
    used, checkpoint = found
    try:
        agent.load_state_dict(checkpoint["agent"])
        agent.load_optimizer_state(checkpoint["optimizers"])
        agent.load_planner_state(checkpoint.get("planner"))
    except Exception as error:
        differ = config_differences(previous_config, config) if config is not None else []
        hint = (f"keys that differ from the run's config.yaml: {', '.join(differ[:8])}" if differ else
                "a changed model, planner or expl_behavior key?")
        raise tools.ConfigError(f"cannot resume from {used}: {type(error).__name__}: {error}. The checkpoint does "
                                f"not fit this config ({hint}); use a new --logdir or the run's config.yaml "
                                f"settings") from error
    counters.update(checkpoint["counters"])
    tools.set_rng_state(checkpoint["rng"])
    sample_rng.bit_generator.state = checkpoint["sample_rng"]
    env = getattr(env, "unwrapped", env)
    if checkpoint.get("env") is not None and hasattr(env, "load_state_dict"):
        env.load_state_dict(checkpoint["env"])
    return used


def _merge_defaults(base: dict, override: Mapping[str, Any]) -> dict:
    out = dict(base)
    for key, value in override.items():
        nested = isinstance(value, Mapping) and isinstance(out.get(key), dict)
        out[key] = _merge_defaults(out[key], value) if nested else value
    return out


def load_run(logdir: pathlib.Path, device: str = "cpu", overrides: Mapping[str, Any] | None = None,
             need_episodes: bool = True, planner_state: bool = True):
    """A run directory, for analysis -> ``(config, agent with the checkpoint's weights in eval
    mode, episodes oldest first)``. Keys the run's config.yaml predates take today's defaults;
    ``overrides`` (top-level keys, e.g. ``{"eval_plan": True}``) replace the run's own; nothing is
    trained or written. ``need_episodes=False``: the episodes may be missing (an empty list).
    ``planner_state=False``: the checkpoint's meta-head is not loaded (for a planner of another kind
    than the run trained, e.g. ``plan_mpc``, which has none)."""
    logdir = pathlib.Path(logdir)
    for needed in ("config.yaml", CHECKPOINT):
        if not (logdir / needed).exists():
            raise tools.ConfigError(f"{logdir} has no {needed}: is it a run directory (runs/.../<seed>)?")
    import envs   # as train() does: the env modules load on demand

    config = tools.Config({**_merge_defaults(tools.load_config([], []).to_dict(),
                                             tools.read_blocks(logdir / "config.yaml")), **(overrides or {})})
    env = envs.make_env(config.task, env_config(config, Schedule.from_config(config)), seed=config.seed)
    agent = Dreamer(env.observation_space, env.action_space, config, torch.device(device))
    env.close()
    found = read_checkpoint(logdir / CHECKPOINT, agent.device)
    if found is None:
        raise tools.ConfigError(f"{logdir} has no readable checkpoint")
    try:
        agent.load_state_dict(found[1]["agent"])
    except (KeyError, RuntimeError) as error:   # not this library's checkpoint, or another model's
        raise tools.ConfigError(f"{found[0]} does not fit the run's config.yaml ({type(error).__name__}: "
                                f"{str(error).splitlines()[0]})") from None
    checkpoint = found[1]
    if planner_state:
        agent.load_planner_state(checkpoint.get("planner"))
    agent.eval()
    episodes = replay_lib.load_episodes(logdir / "train_eps") if need_episodes else []
    if need_episodes and not episodes:
        raise tools.ConfigError(f"{logdir}/train_eps holds no episodes")
    return config, agent, episodes


def trim_metrics(path: pathlib.Path, last_step: int) -> None:
    """After a crash, drop metric lines logged past the checkpoint the run resumes from."""
    if not path.exists():
        return
    kept = [line for line in path.read_text().splitlines() if line and json.loads(line)["step"] <= last_step]
    tools.atomic_write_bytes(path, ("\n".join(kept) + "\n" if kept else "").encode())


_LEAKED: list[np.ndarray] = []


def _memory_test_hook() -> None:
    """Tests only: with ``DREAMER_TEST_LEAK_MB`` set, keep that many more MB alive at every log (a
    synthetic leak for the memory warning's test)."""
    megabytes = float(os.environ.get("DREAMER_TEST_LEAK_MB", 0) or 0)
    if megabytes > 0:
        _LEAKED.append(np.ones(int(megabytes * 2**20), np.uint8))   # written, so resident


def train(config) -> dict[str, Any]:
    """Train (or resume) the run in ``config.logdir``; returns the final counters."""
    import envs  # imported here so that `--help` and config errors need no simulator

    if not config.logdir:
        raise tools.ConfigError("no logdir: pass --logdir runs/NAME (an existing logdir resumes)")
    logdir = pathlib.Path(config.logdir).expanduser()
    logdir.mkdir(parents=True, exist_ok=True)
    lock = tools.LogdirLock(logdir)   # one run per logdir
    # launched by the runner (a retry or rerun): the run it replaces may still be checkpointing
    lock.acquire(wait=120.0 if os.environ.get(tools.PARENT_PID_ENV) else 0.0)
    try:
        return _train(config, logdir, envs)
    finally:
        lock.release()


def _train(config, logdir: pathlib.Path, envs) -> dict[str, Any]:
    for directory in (logdir, logdir / "train_eps"):   # temp files of writes a kill interrupted
        if directory.exists():
            tools.remove_stale_temp_files(directory)
    previous_config = tools.read_blocks(logdir / "config.yaml") if (logdir / "config.yaml").exists() else None
    device = tools.resolve_device(config.device)
    tools.set_deterministic(config.deterministic_run)
    schedule = Schedule.from_config(config)
    tools.set_seed(config.seed)

    train_env = envs.make_env(config.task, env_config(config, schedule, bsuite_csv_dir=logdir / "bsuite"), seed=config.seed)
    config, changes = fit_to_env(config, {k: tuple(v.shape) for k, v in train_env.observation_space.spaces.items()},
                                 bool(getattr(train_env.action_space, "discrete", False)))
    for line in changes:
        print(line, file=sys.stderr)
    tools.save_config(config, logdir / "config.yaml")   # as resolved: analysis and resumes rebuild the same agent
    agent = Dreamer(train_env.observation_space, train_env.action_space, config, device)
    replay = replay_lib.Replay(config.dataset_size)
    episode_dir = logdir / "train_eps"
    loaded = drop_stale_keys(replay_lib.load_episodes(episode_dir, config.dataset_size), train_env.observation_space)
    for episode in loaded:
        replay.add_episode(episode)
    sample_rng = np.random.default_rng(config.seed)
    # An episode file holds its first observation and one entry per env step.
    counters = {"step": sum(len(e["reward"]) - 1 for e in loaded), "updates": 0, "episodes": len(loaded),
                "train_credit": 0.0, "pretrain_done": 0, "elapsed": 0.0,  # elapsed: training seconds, all starts
                "nonfinite_updates": 0, "env_errors": 0}

    checkpoint_path = logdir / CHECKPOINT
    used = load_checkpoint(checkpoint_path, agent, counters, sample_rng, train_env, previous_config, config)
    if used is not None:
        if counters.pop("pretrained", False) and not counters["pretrain_done"]:   # a checkpoint from before the counter
            counters["pretrain_done"] = config.pretrain
        trim_metrics(logdir / "metrics.jsonl", counters["step"] * config.action_repeat)
        print(f"Resuming {logdir} at step {counters['step']} from {used.name} ({len(loaded)} episodes, "
              f"{len(replay)} replay steps)", file=sys.stderr)
        if counters["step"] > 0 and not loaded:   # the prefill is behind the counter: it will not run again
            print(f"warning: {used.name} is at step {counters['step']} but {episode_dir} holds no episodes (the "
                  f"replay was removed or moved): training goes on from new episodes alone, without a prefill. "
                  f"To start over, delete {checkpoint_path} too, or use a new --logdir", file=sys.stderr)
    # The machine of this start, beside the run's clock: the wall time of each start is read against it.
    tools.append_machine_record(logdir, device, step=counters["step"] * config.action_repeat,   # frames, as metrics
                                elapsed_seconds=round(counters["elapsed"], 1))
    # TensorBoard drops events at and after purge_step: those a crash logged past the checkpoint.
    logger = tools.Logger(logdir, purge_step=counters["step"] * config.action_repeat + 1 if counters["step"] else None)
    if agent.plan_precision is not None:   # plan_precision auto: say what it chose, once, and log it
        print(f"plan_precision auto -> {agent.plan_precision[1]}", file=sys.stderr)
        logger.write(counters["step"] * config.action_repeat, {"plan_precision": float(agent.plan_precision[0])})
    if device.type == "cpu":   # the update's precision: said once; logged when auto chose it (as plan_precision)
        print(f"cpu_precision {config.cpu_precision} -> {agent.cpu_precision_reason}", file=sys.stderr)
        if config.cpu_precision == "auto":
            logger.write(counters["step"] * config.action_repeat, {"cpu_precision": float(agent.cpu_precision)})
    if device.type == "cpu" and config.cpu_precision == 16 and not planner_precision.native_bf16(device)[0]:
        print(f"warning: cpu_precision 16 on a CPU without native bf16: {planner_precision.native_bf16(device)[1]}; "
              f"its updates are emulated and likely slower than fp32 (cpu_precision 32)", file=sys.stderr)

    save_checkpoint = lambda: write_checkpoint(checkpoint_path, agent, counters, sample_rng, train_env)

    stop = StopFlag()
    stop.install()
    accumulator = tools.MetricAccumulator()
    progress = tools.progress_bar(schedule.total_steps, counters["step"])
    step_timer, update_timer = tools.Timer(), tools.Timer()
    eta = tools.RunEta(schedule.total_steps, schedule.prefill, schedule.updates_per_step, config.pretrain,
                       budget=tools.parse_duration(config.time_budget) or float("inf"))
    memory_watch = tools.MemoryWatch(config.memory_warn_factor)
    eta_printed = False
    step_timer.rate(counters["step"]), update_timer.rate(counters["updates"])
    random_policy = exploration.Random(train_env.action_space)
    eval_env = None

    def rebuild_env(env):
        with contextlib.suppress(Exception):
            env.close()
        return envs.make_env(config.task, env_config(config, schedule), seed=config.seed + counters["env_errors"])

    def reset_env(env):
        """Reset ``env``; a failing reset rebuilds it (3 tries) -> ``(env, first observation)``."""
        for _ in range(3):
            try:
                return env, env.reset(seed=config.seed + counters["episodes"])[0]
            except Exception as error:   # a simulator fault: count it, rebuild, try again
                counters["env_errors"] += 1
                last = error
                env = rebuild_env(env)
        raise tools.RunError(f"the {config.task} env fails on every reset ({type(last).__name__}: {last}); "
                             f"the run stops (checkpoint written)")

    train_env, obs = reset_env(train_env)
    current = [empty_step(obs, agent.action_dim)]
    state, episode_return = None, 0.0
    last_log = last_eval = last_checkpoint = last_video = counters["step"]
    last_episode = None   # the latest finished training episode, kept for the videos (video_every > 0)
    budget = tools.parse_duration(config.time_budget) or float("inf")  # seconds; steps or budget, first wins
    started, spent_before = time.monotonic(), counters["elapsed"]
    nonfinite_in_a_row, run_error = 0, None
    try:
        while counters["step"] < schedule.total_steps and counters["elapsed"] < budget and not stop.requested:
            tick, update_seconds = time.perf_counter(), 0.0
            # ---- act
            if counters["step"] < schedule.prefill:
                action = random_policy.act(torch.zeros(1, 1))
                post = None
            else:
                post, prior, embed = agent.observe(obs, state, is_first=len(current) == 1)
                if agent.planner is not None:
                    # A resumed run restarts its episode; so does the planner's plan.
                    action = agent.plan(agent.planner, post, prior, embed, len(current) - 1, schedule.time_limit,
                                        explore=schedule.explores(counters["step"]))
                    # act() just made a new plan iff it executed that plan's first action (plan_pos 1).
                    current[-1][visualize.REPLAN_KEY] = np.float32(agent.planner.plan_pos == 1)
                else:
                    action = agent.act(post, "explore" if schedule.explores(counters["step"]) else "sample")
            action_np = action[0].cpu().numpy().astype(np.float32)
            try:
                obs, reward, terminated, truncated, info = train_env.step(action_np)
            except Exception as error:   # a simulator fault ends the episode as truncated; the env is rebuilt
                counters["env_errors"] += 1
                print(f"warning: {config.task} env step failed ({type(error).__name__}: {error}); the episode ends "
                      f"here ({len(current) - 1} steps kept) and the env is rebuilt", file=sys.stderr)
                if post is not None and agent.planner is not None:
                    agent.planner.record(0.0, True)
                    agent.planner.episode_metrics()
                if len(current) > 1:
                    current[-1] = dict(current[-1], is_last=np.float32(1.0))
                    replay_lib.save_episode(episode_dir, stack_episode(current))
                    counters["episodes"] += 1
                train_env, obs = reset_env(rebuild_env(train_env))
                current, state, episode_return = [empty_step(obs, agent.action_dim)], None, 0.0
                continue
            done = terminated or truncated
            state = (post, action) if post is not None else None
            if post is not None and agent.planner is not None:
                agent.planner.record(reward, done)
                accumulator.add(agent.planner.maybe_train(counters["step"] + 1, should_stop=lambda: stop.requested))
            step = {**{k: np.asarray(v) for k, v in obs.items()}, "action": action_np, "reward": np.float32(reward),
                    "is_first": np.float32(0.0), "is_last": np.float32(done), "is_terminal": np.float32(terminated)}
            if len(current) == 1:
                replay.add(current[0])
            replay.add(step)
            current.append(step)
            episode_return += reward
            counters["step"] += 1
            counters["elapsed"] = spent_before + time.monotonic() - started
            frames = counters["step"] * config.action_repeat

            # ---- episode end
            if done:
                episode = stack_episode(current)
                replay_lib.save_episode(episode_dir, episode)
                last_episode = episode if schedule.video_every else None
                counters["episodes"] += 1
                scalars = {"episode_return": episode_return, "episode_length": float(len(current) - 1),
                           "episodes": float(counters["episodes"])}
                scalars.update(info.get("episode_log", {}))
                if agent.planner is not None and post is not None:
                    scalars.update(agent.planner.episode_metrics())
                logger.write(frames, scalars)
                train_env, obs = reset_env(train_env)
                current, state, episode_return = [empty_step(obs, agent.action_dim)], None, 0.0

            # ---- learn
            if counters["step"] >= schedule.prefill and len(replay) >= config.batch_length:
                pretraining = counters["pretrain_done"] < config.pretrain   # a counter: a resumed run does the rest
                if pretraining:
                    updates = config.pretrain - counters["pretrain_done"]
                    print(f"pretraining: {updates} updates", file=sys.stderr, flush=True)
                else:
                    counters["train_credit"] += schedule.updates_per_step
                    updates = int(counters["train_credit"])
                    counters["train_credit"] -= updates
                for done_updates in range(updates):
                    update_started = time.perf_counter()
                    if stop.requested:   # between updates; what is left waits for the resumed run
                        if not pretraining:
                            counters["train_credit"] += updates - done_updates
                        break
                    metrics = agent.update(replay.sample(config.batch_size, config.batch_length, sample_rng))
                    if bool(metrics.pop("nonfinite")):   # skipped: parameters and optimiser state untouched
                        counters["nonfinite_updates"] += 1
                        nonfinite_in_a_row += 1
                        if nonfinite_in_a_row >= config.max_nonfinite_updates:
                            raise tools.RunError(
                                f"{nonfinite_in_a_row} updates in a row had a non-finite loss or gradient (all "
                                f"skipped); the run stops with its last finite checkpoint. Lower the learning "
                                f"rates or check the data")
                    else:
                        nonfinite_in_a_row = 0
                        accumulator.add(metrics)
                    counters["updates"] += 1
                    counters["pretrain_done"] += int(pretraining)
                    seconds = time.perf_counter() - update_started
                    update_seconds += seconds
                    eta.add_update(seconds)

            # ---- log, evaluate, checkpoint
            if counters["step"] - last_log >= schedule.log_every:
                scalars = accumulator.means()
                if agent.planner is not None:
                    scalars.update(agent.planner.log_metrics())
                scalars.update(fps=step_timer.rate(counters["step"]) * config.action_repeat,
                               updates_per_second=update_timer.rate(counters["updates"]),
                               updates=float(counters["updates"]), replay_steps=float(len(replay)),
                               nonfinite_updates=float(counters["nonfinite_updates"]),
                               env_errors=float(counters["env_errors"]),
                               elapsed_seconds=counters["elapsed"])   # training wall time, all starts
                _memory_test_hook()
                rss = tools.resident_memory_bytes()
                scalars.update(memory_rss_gib=rss / 2**30, replay_gib=replay.nbytes / 2**30)
                if counters["step"] >= schedule.prefill:
                    warning = memory_watch.check(rss, replay.nbytes, counters["step"])
                    if warning:
                        progress.write(warning, file=sys.stderr)
                logger.write(frames, scalars)
                last_log = counters["step"]
            if (schedule.video_every and counters["step"] - last_video >= schedule.video_every
                    and counters["step"] >= schedule.prefill and len(replay) >= config.batch_length):
                video_rng = np.random.default_rng([config.seed, counters["step"]])   # sample_rng stays untouched
                visualize.log_run(logger, frames, agent, config,
                                  replay.sample(config.video_batch, config.batch_length, video_rng), last_episode)
                last_video = counters["step"]
            if counters["step"] - last_eval >= schedule.eval_every:
                eval_env = eval_env or envs.make_env(config.task, env_config(config, schedule), seed=config.seed + 10**6)
                summaries = run_episodes(eval_env, agent, config.eval_episode_num,
                                         seed=config.seed + 10**6 + counters["step"], time_limit=schedule.time_limit,
                                         should_stop=lambda: stop.requested)
                if summaries:   # None: a stop request abandoned the evaluation
                    keys = dict.fromkeys(k for summary in summaries for k in summary)
                    logger.write(frames, {k: float(np.mean([s[k] for s in summaries if k in s])) for k in keys})
                last_eval = counters["step"]
            if counters["step"] - last_checkpoint >= schedule.checkpoint_every:
                save_checkpoint()
                last_checkpoint = counters["step"]
            if post is not None:   # a policy step: its cost without its updates
                eta.add_step(time.perf_counter() - tick - update_seconds)
            if not eta_printed and eta.known(min_updates=20, min_steps=10):
                progress.write(eta.summary(device.type, counters["step"], counters["pretrain_done"], counters["elapsed"]),
                               file=sys.stderr)
                eta_printed = True
            progress.update(1)
            progress.set_postfix_str(f"updates {counters['updates']}, ep {counters['episodes']}, "
                                     f"{eta.postfix(counters['step'], counters['pretrain_done'], counters['elapsed'])}", refresh=False)
    except OSError as error:
        if not tools.is_disk_full(error):
            raise
        run_error = disk_full(error)
    finally:
        try:
            save_checkpoint()
        except OSError as error:
            if not tools.is_disk_full(error):
                raise
            run_error = run_error or disk_full(error)
        stop.uninstall()
        progress.close()
        logger.close()
        train_env.close()
        if eval_env is not None:
            eval_env.close()
    if run_error is not None:
        raise run_error
    if stop.requested:
        print(f"stopped at step {counters['step']} ({counters['step'] * config.action_repeat} frames, "
              f"{counters['updates']} updates); checkpoint written to {checkpoint_path}; rerun the same command "
              f"to resume", file=sys.stderr)
    mark_done_if_finished(logdir, counters, schedule.total_steps, budget, config)
    return dict(counters)


def disk_full(error: OSError) -> "tools.RunError":
    return tools.RunError(f"disk full while writing {error.filename or 'a file'}: the files written before are "
                          f"intact (writes are atomic); free space and rerun the same command to resume")


def mark_done_if_finished(logdir: pathlib.Path, counters: Mapping[str, Any], total_steps: int, budget: float,
                          config) -> None:
    """Write ``done.json`` when the run reached its steps or its time budget (not when it was stopped)."""
    if counters["step"] >= total_steps or counters["elapsed"] >= budget:
        tools.write_done_marker(logdir, frames=counters["step"] * config.action_repeat, steps=config.steps,
                                elapsed_s=counters["elapsed"], time_budget=config.time_budget,
                                reason="steps" if counters["step"] >= total_steps else "time_budget")


def parse_args(argv: list[str], description: str = __doc__):
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="Any config key can be set as --key value (nested: --actor.lr 3e-5).")
    parser.add_argument("--configs", nargs="*", default=[], help="named blocks of configs.yaml, merged in order")
    args, rest = parser.parse_known_args(argv)
    return tools.load_config(args.configs, rest)


def main(argv: list[str] | None = None, train_fn=None, description: str = __doc__) -> int:
    """Parse the command line and run ``train_fn`` (default :func:`train`); a problem the user
    fixes exits 2 with one line."""
    import envs
    from envs import gl

    tools.die_with_parent()
    try:
        config = parse_args(sys.argv[1:] if argv is None else argv, description)
        (train_fn or train)(config)
    except (tools.ConfigError, envs.UnknownTaskError, gl.HeadlessGLError, ImportError) as error:
        # Problems the user fixes (a key, a task name, a missing package): one line, no traceback.
        print(f"error: {error}", file=sys.stderr)
        return 2
    except tools.RunError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    except OSError as error:
        if not tools.is_disk_full(error):
            raise
        print(f"error: {disk_full(error)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
