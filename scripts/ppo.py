"""Model-free PPO baseline: the paper's reference on the maze, usable on every suite of the library.

    python scripts/ppo.py --configs maze --logdir runs/ppo_maze
    python scripts/ppo.py --configs maze tiny --steps 600 --logdir runs/ppo_smoke

The suite block (``--configs maze``, ``crafter``, ``dmc_vision``) gives the env settings (task, size,
action_repeat, time_limit, the suite's own block) and the run keys (steps, log_every,
checkpoint_every, seed, logdir, device); the nested ``ppo:`` block of configs.yaml gives every PPO
hyperparameter (``--ppo.lr 1e-4`` on the command line). The run lives in its logdir exactly as a
Dreamer run does: ``config.yaml``, ``metrics.jsonl`` and TensorBoard events with the same names
(``episode_return``, ``episode_length``, ``episodes``, the env's ``episode_log`` scalars, ``fps``;
``step`` = env frames), plus ``ppo_*`` update metrics and ``checkpoint.pt``. Rerunning on the same
logdir resumes; a finished run exits at once; SIGINT/SIGTERM stop after the current step and write
the checkpoint.

The PPO maths (GAE, clipped surrogate, minibatch epochs) is ``planner/ppo.py``, shared with the
planner's meta-head; this file is the network, the rollout buffer and the loop. One env, no
vectorisation (the library runs one env per process). Choices made here:

* Network: one shared trunk (CleanRL ``ppo_atari``, the Nature CNN): the image keys that
  ``encoder.cnn_keys`` selects are stacked on channels and go through conv 8/4, 4/2, 3/1 with
  ``cnn_depth x (1, 2, 2)`` channels and a ``cnn_units`` ReLU layer; the vector keys that
  ``encoder.mlp_keys`` selects go, symlog-squashed (Dreamer's ``symlog_inputs``, stateless instead
  of a running observation normaliser), through ``mlp_layers x mlp_units`` ReLU layers. The two
  feature vectors are concatenated and read by a linear policy head (init gain 0.01) and a linear
  value head (gain 1). Sharing the trunk halves the CNN compute of a pixel update; the trunk's
  features are computed once per minibatch and read by both heads.
* Continuous actions: a Gaussian with a state-independent learned log-std (CleanRL
  ``ppo_continuous_action``), *clipped* to the action box in the env, not tanh-squashed. The
  log-prob and the closed-form entropy are those of the unclipped sample, so ratios stay exact and
  finite; a tanh squash needs an atanh of saturated actions to re-evaluate log-probs (infinite at
  +-1) and has no closed-form entropy for the bonus. Discrete (one-hot) actions: a categorical over
  the logits; the env gets the one-hot vector.
* Rewards are divided by the running std of the discounted return and clipped (gymnasium's
  ``NormalizeReward``, CleanRL ``ppo_continuous_action``; Huang et al. 2022, "reward scaling"):
  the maze's -10 per step baseline would otherwise give returns of -10^4 for the critic to fit,
  and sign clipping (``ppo_atari``) would erase its shaping terms.
* Time-limit truncation bootstraps: the last reward of a truncated episode gets
  ``gamma * V(final observation)`` added and the episode is cut there, so GAE neither treats the
  time limit as a terminal state nor reaches across the reset.
* Checkpoints hold the partly filled rollout buffer too. A resumed run restarts its episode (as
  Dreamer's does), so the saved buffer's last transition is closed as a truncation, bootstrapped
  with the value of the observation it reached.
"""

from __future__ import annotations

import math
import pathlib
import sys
import time
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import distributions  # noqa: E402
import dreamer  # noqa: E402
import networks  # noqa: E402
import tools  # noqa: E402
from planner import ppo  # noqa: E402

CHECKPOINT = "checkpoint.pt"
METRIC_NAMES = {
    "policy_loss": "ppo_policy_loss",
    "value_loss": "ppo_value_loss",
    "entropy": "ppo_entropy",
    "approx_kl": "ppo_approx_kl",
    "clip_fraction": "ppo_clip_fraction",
}


# --------------------------------------------------------------------------- network


def nature_cnn(in_shape: Sequence[int], depth: int, units: int) -> tuple[nn.Sequential, int]:
    """The Nature-DQN conv stack (Mnih et al. 2015, CleanRL ``ppo_atari``) with ``depth`` x (1, 2, 2)
    channels, flattened, then Linear(units) + ReLU: ``[B, C, H, W]`` floats -> ``[B, units]``.

    Images under 64 pixels (``maze_small``'s 32x32) start with a 4/2 conv instead of 8/4: the
    Nature stack would leave 32x32 with no pixels after its third conv."""
    height, width, channels = in_shape
    first = (8, 4) if min(height, width) >= 64 else (4, 2)
    convs = nn.Sequential(
        nn.Conv2d(channels, depth, *first),
        nn.ReLU(),
        nn.Conv2d(depth, 2 * depth, 4, 2),
        nn.ReLU(),
        nn.Conv2d(2 * depth, 2 * depth, 3, 1),
        nn.ReLU(),
        nn.Flatten(),
    )
    for layer in convs:
        if isinstance(layer, nn.Conv2d):
            nn.init.kaiming_normal_(layer.weight, nonlinearity="relu")
            nn.init.zeros_(layer.bias)
    try:
        with torch.no_grad():
            flat = convs(torch.zeros(1, channels, height, width)).shape[-1]
    except RuntimeError as error:
        raise tools.ConfigError(
            f"ppo: images of {height}x{width} are too small for the CNN (4/2, 4/2, 3/1 convs "
            f"need at least 18x18); use a larger --size"
        ) from error
    fc = ppo.mlp(flat, units, layers=0)  # one He-initialised Linear
    return nn.Sequential(convs, fc, nn.ReLU()), units


class ActorCritic(nn.Module):
    """Shared trunk, policy head and value head (batch-major ``[B, ...]`` obs dicts).

    ``features(obs) -> [B, F]``; ``dist(features)`` -> a distribution whose ``log_prob(action)`` and
    ``entropy()`` are ``[B]`` (actions ``[B, A]`` floats for continuous tasks, ``[B]`` indices for
    discrete ones); ``value(features) -> [B]``; ``env_action(action)`` -> what the env takes.
    """

    def __init__(self, obs_shapes: Mapping[str, Sequence[int]], action_space, cnn_keys: str, mlp_keys: str, cfg):
        super().__init__()
        self.cnn_shapes, self.mlp_shapes = networks.select_keys(obs_shapes, cnn_keys, mlp_keys)
        if not self.cnn_shapes and not self.mlp_shapes:
            raise tools.ConfigError(
                f"ppo: encoder.cnn_keys '{cnn_keys}' and encoder.mlp_keys '{mlp_keys}' select none "
                f"of the observations {sorted(obs_shapes)}"
            )
        self.discrete = bool(getattr(action_space, "discrete", False))
        self.action_dim = int(action_space.shape[0])
        self.register_buffer("low", torch.as_tensor(action_space.low, dtype=torch.float32), persistent=False)
        self.register_buffer("high", torch.as_tensor(action_space.high, dtype=torch.float32), persistent=False)
        feat_dim = 0
        if self.cnn_shapes:
            sizes = {tuple(s[:2]) for s in self.cnn_shapes.values()}
            if len(sizes) > 1:
                raise tools.ConfigError(
                    f"ppo: the image keys {sorted(self.cnn_shapes)} have different sizes {sorted(sizes)}"
                )
            channels = sum(s[-1] for s in self.cnn_shapes.values())
            self.cnn, out = nature_cnn((*next(iter(sizes)), channels), cfg.cnn_depth, cfg.cnn_units)
            feat_dim += out
        if self.mlp_shapes:
            in_dim = sum(max(1, math.prod(s)) for s in self.mlp_shapes.values())
            self.mlp = nn.Sequential(ppo.mlp(in_dim, cfg.mlp_units, cfg.mlp_units, cfg.mlp_layers - 1), nn.ReLU())
            feat_dim += cfg.mlp_units
        self.policy_head = ppo.mlp(feat_dim, self.action_dim, layers=0, out_gain=0.01)
        self.value_head = ppo.mlp(feat_dim, 1, layers=0, out_gain=1.0)
        if not self.discrete:
            self.log_std = nn.Parameter(torch.full((self.action_dim,), float(cfg.init_log_std)))

    @property
    def keys(self) -> list[str]:
        return [*self.cnn_shapes, *self.mlp_shapes]

    def features(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        parts = []
        if self.cnn_shapes:
            image = torch.cat([obs[k] for k in self.cnn_shapes], -1)
            image = image.float() / 255.0 if image.dtype == torch.uint8 else image.float()
            parts.append(self.cnn(image.permute(0, 3, 1, 2)))
        if self.mlp_shapes:
            vectors = torch.cat([obs[k].reshape(obs[k].shape[0], -1).float() for k in self.mlp_shapes], -1)
            parts.append(self.mlp(distributions.symlog(vectors)))
        return torch.cat(parts, -1) if len(parts) > 1 else parts[0]

    def dist(self, feat: torch.Tensor) -> torch.distributions.Distribution:
        out = self.policy_head(feat)
        if self.discrete:
            return torch.distributions.Categorical(logits=out)
        std = self.log_std.exp().expand_as(out)
        return torch.distributions.Independent(torch.distributions.Normal(out, std), 1)

    def value(self, feat: torch.Tensor) -> torch.Tensor:
        return self.value_head(feat).squeeze(-1)

    def env_action(self, action: torch.Tensor) -> torch.Tensor:
        """Sampled actions -> env actions: one-hot vectors, or the Gaussian sample clipped to the box."""
        if self.discrete:
            return nn.functional.one_hot(action.long(), self.action_dim).float()
        return torch.maximum(torch.minimum(action, self.high), self.low)


class SharedTrunk:
    """``actor(index)`` / ``critic(index)`` for :func:`planner.ppo.ppo_update`, over rollout indices.

    ``ppo_update`` calls both with the same minibatch index tensor; the trunk's features are
    computed on the first call and reused by the second (keyed on the tensor's identity).
    """

    def __init__(self, net: ActorCritic, rollout: "Rollout"):
        self._net, self._rollout = net, rollout
        self._index, self._feat = None, None

    def _features(self, index: torch.Tensor) -> torch.Tensor:
        if index is not self._index:
            self._index, self._feat = index, self._net.features(self._rollout.obs_at(index))
        return self._feat

    def actor(self, index: torch.Tensor) -> torch.distributions.Distribution:
        return self._net.dist(self._features(index))

    def critic(self, index: torch.Tensor) -> torch.Tensor:
        return self._net.value(self._features(index))

    def clear(self) -> None:
        self._index, self._feat = None, None


# --------------------------------------------------------------------------- rollout, reward scale


def torch_dtype(dtype) -> torch.dtype:
    return torch.from_numpy(np.zeros(0, dtype=dtype)).dtype


class Rollout:
    """Preallocated on-policy buffer of ``length`` policy steps, time-major ``[T, ...]``.

    Row t holds the observation the agent acted on, its action, the action's log-prob, the value,
    the (scaled, truncation-bootstrapped) reward of the transition and ``done`` = the episode ended
    with it. ``pos`` rows are filled.
    """

    def __init__(
        self,
        length: int,
        obs_spaces: Mapping[str, Any],
        keys: Sequence[str],
        action_dim: int,
        discrete: bool,
        device: torch.device,
    ):
        self.length, self.pos = int(length), 0
        self.obs = {
            k: torch.zeros((self.length, *obs_spaces[k].shape), dtype=torch_dtype(obs_spaces[k].dtype), device=device)
            for k in keys
        }
        self.action = (
            torch.zeros(self.length, dtype=torch.long, device=device)
            if discrete
            else torch.zeros(self.length, action_dim, device=device)
        )
        self.log_prob, self.value, self.reward, self.done = (torch.zeros(self.length, device=device) for _ in range(4))

    FIELDS = ("action", "log_prob", "value", "reward", "done")

    @property
    def full(self) -> bool:
        return self.pos >= self.length

    def obs_at(self, index) -> dict[str, torch.Tensor]:
        return {k: v[index] for k, v in self.obs.items()}

    def add(self, obs: Mapping[str, torch.Tensor], action, log_prob, value, reward: float, done: bool) -> None:
        t = self.pos
        for k, v in self.obs.items():
            v[t] = obs[k][0]
        self.action[t], self.log_prob[t], self.value[t] = action[0], log_prob[0], value[0]
        self.reward[t], self.done[t] = reward, float(done)
        self.pos += 1

    def state_dict(self) -> dict[str, Any]:
        rows = slice(0, self.pos)
        return {
            "pos": self.pos,
            "obs": {k: v[rows].cpu().clone() for k, v in self.obs.items()},
            **{f: getattr(self, f)[rows].cpu().clone() for f in self.FIELDS},
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        pos = int(state["pos"])
        if pos > self.length or set(state["obs"]) != set(self.obs):
            raise ValueError(
                f"a rollout of {pos} steps with keys {sorted(state['obs'])} does not fit a buffer of "
                f"{self.length} steps with keys {sorted(self.obs)}"
            )
        for k, v in self.obs.items():
            v[:pos] = state["obs"][k].to(v.device)
        for f in self.FIELDS:
            getattr(self, f)[:pos] = state[f].to(self.value.device)
        self.pos = pos


class RewardScaler:
    """Rewards divided by the running std of the discounted return, then clipped to +-``clip``
    (gymnasium's ``NormalizeReward``); the identity when not ``enabled``."""

    def __init__(self, gamma: float, clip: float, enabled: bool, epsilon: float = 1e-8):
        self.gamma, self.clip, self.enabled, self.epsilon = gamma, clip, enabled, epsilon
        self.ret, self.mean, self.var, self.count = 0.0, 0.0, 1.0, 1e-4

    def __call__(self, reward: float, done: bool) -> float:
        if not self.enabled:
            return float(reward)
        self.ret = self.ret * self.gamma + float(reward)
        delta, total = self.ret - self.mean, self.count + 1.0  # running mean/var of the return (Chan et al.)
        self.mean += delta / total
        self.var = (self.var * self.count + delta * delta * self.count / total) / total
        self.count = total
        if done:
            self.ret = 0.0
        return float(np.clip(reward / math.sqrt(self.var + self.epsilon), -self.clip, self.clip))

    @property
    def scale(self) -> float:
        return 1.0 / math.sqrt(self.var + self.epsilon) if self.enabled else 1.0

    def state_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load_state_dict(self, state: Mapping[str, float]) -> None:
        self.mean, self.var, self.count = state["mean"], state["var"], state["count"]
        self.ret = 0.0  # a resumed run restarts its episode


# --------------------------------------------------------------------------- update


def update(
    net: ActorCritic, optimizer: torch.optim.Optimizer, rollout: Rollout, bootstrap: torch.Tensor, cfg, lr: float
) -> dict[str, float]:
    """GAE over the full rollout, then ``ppo.epochs`` epochs of clipped PPO -> ``ppo_*`` metrics."""
    next_values = torch.cat([rollout.value[1:], bootstrap.reshape(1)])
    advantage, returns = ppo.gae(rollout.reward, rollout.value, next_values, rollout.done, cfg.gamma, cfg.lmbda)
    for group in optimizer.param_groups:
        group["lr"] = lr
    trunk = SharedTrunk(net, rollout)
    batch = {
        "obs": torch.arange(rollout.length, device=rollout.value.device),
        "action": rollout.action,
        "log_prob": rollout.log_prob,
        "advantage": advantage,
        "return": returns,
    }
    metrics = ppo.ppo_update(
        trunk.actor,
        trunk.critic,
        optimizer,
        batch,
        num_epochs=cfg.epochs,
        sub_batch_size=cfg.minibatch_size,
        clip_epsilon=cfg.clip,
        entropy_eps=cfg.entropy_coef,
        critic_coef=cfg.value_coef,
        value_loss_kind=cfg.value_loss,
        normalize_advantage=cfg.normalize_advantage,
        max_grad_norm=cfg.max_grad_norm if cfg.max_grad_norm > 0 else None,
    )
    trunk.clear()
    scalars = {METRIC_NAMES[k]: v for k, v in metrics.items() if k in METRIC_NAMES}
    explained = ppo.explained_variance(rollout.value, returns)
    if not math.isnan(explained):
        scalars["ppo_explained_variance"] = explained
    scalars["ppo_lr"] = lr
    rollout.pos = 0
    return scalars


# --------------------------------------------------------------------------- run


def train(config) -> dict[str, Any]:
    """Train (or resume) the PPO run in ``config.logdir``; returns the final counters."""
    import envs  # imported here so that `--help` and config errors need no simulator

    if not config.logdir:
        raise tools.ConfigError("no logdir: pass --logdir runs/NAME (an existing logdir resumes)")
    cfg = config.ppo
    logdir = pathlib.Path(config.logdir).expanduser()
    schedule = dreamer.Schedule.from_config(config)
    device = tools.resolve_device(config.device)
    checkpoint_path = logdir / CHECKPOINT
    checkpoint = None
    if checkpoint_path.exists():
        try:
            checkpoint = torch.load(checkpoint_path, map_location=device, weights_only=False)
        except Exception as error:
            raise tools.ConfigError(
                f"cannot read {checkpoint_path}: {type(error).__name__}: {error}; use a new --logdir"
            ) from error
        if checkpoint["counters"]["step"] >= schedule.total_steps:
            print(
                f"{logdir} has finished ({checkpoint['counters']['step']} of {schedule.total_steps} steps); "
                f"raise --steps to train on",
                file=sys.stderr,
            )
            if tools.read_done_marker(logdir) is None:
                tools.write_done_marker(
                    logdir,
                    frames=checkpoint["counters"]["step"] * config.action_repeat,
                    steps=config.steps,
                    elapsed_s=checkpoint["counters"].get("elapsed", 0.0),
                    time_budget=config.time_budget,
                    reason="steps",
                )
            return dict(checkpoint["counters"])
    logdir.mkdir(parents=True, exist_ok=True)
    tools.save_config(config, logdir / "config.yaml")
    tools.set_deterministic(config.deterministic_run)
    tools.set_seed(config.seed)

    env = envs.make_env(config.task, dreamer.env_config(config, schedule), seed=config.seed)
    obs_spaces = env.observation_space.spaces
    net = ActorCritic(
        {k: tuple(v.shape) for k, v in obs_spaces.items()},
        env.action_space,
        config.encoder.cnn_keys,
        config.encoder.mlp_keys,
        cfg,
    ).to(device)
    optimizer = ppo.adam(net.parameters(), lr=cfg.lr, eps=cfg.adam_eps)
    rollout = Rollout(cfg.rollout_length, obs_spaces, net.keys, net.action_dim, net.discrete, device)
    scaler = RewardScaler(cfg.gamma, cfg.reward_clip, cfg.reward_norm)
    counters = {"step": 0, "updates": 0, "episodes": 0, "elapsed": 0.0}  # elapsed: training seconds, all starts
    num_updates = max(1, schedule.total_steps // cfg.rollout_length)

    if checkpoint is not None:
        try:
            net.load_state_dict(checkpoint["model"])
            optimizer.load_state_dict(checkpoint["optimizer"])
            rollout.load_state_dict(checkpoint["rollout"])
        except Exception as error:
            raise tools.ConfigError(
                f"cannot resume from {checkpoint_path}: {type(error).__name__}: {error}. The "
                f"checkpoint does not fit this config (a changed ppo or encoder key?); use a "
                f"new --logdir or the run's config.yaml settings"
            ) from error
        scaler.load_state_dict(checkpoint["reward_scaler"])
        counters.update(checkpoint["counters"])
        tools.set_rng_state(checkpoint["rng"])
        unwrapped = getattr(env, "unwrapped", env)
        if checkpoint.get("env") is not None and hasattr(unwrapped, "load_state_dict"):
            unwrapped.load_state_dict(checkpoint["env"])
        dreamer.trim_metrics(logdir / "metrics.jsonl", counters["step"] * config.action_repeat)
        print(
            f"Resuming {logdir} at step {counters['step']} ({counters['episodes']} episodes, {counters['updates']} "
            f"updates, {rollout.pos} rollout steps)",
            file=sys.stderr,
        )
    del checkpoint
    logger = tools.Logger(logdir, purge_step=counters["step"] * config.action_repeat + 1 if counters["step"] else None)

    def to_batch(observation) -> dict[str, torch.Tensor]:
        return {k: torch.as_tensor(np.asarray(observation[k]), device=device)[None] for k in net.keys}

    @torch.no_grad()
    def value_of(observation) -> float:
        return float(net.value(net.features(to_batch(observation)))[0])

    def save_checkpoint(observation) -> None:
        """Everything a rerun needs; the rollout's open last transition is closed as a truncation."""
        state = rollout.state_dict()
        if rollout.pos and not bool(state["done"][-1]):
            state["reward"][-1] += cfg.gamma * value_of(observation)
            state["done"][-1] = 1.0
        unwrapped = getattr(env, "unwrapped", env)
        tools.atomic_torch_save(
            {
                "model": net.state_dict(),
                "optimizer": optimizer.state_dict(),
                "rollout": state,
                "reward_scaler": scaler.state_dict(),
                "counters": dict(counters),
                "rng": tools.rng_state(),
                "env": unwrapped.state_dict() if hasattr(unwrapped, "state_dict") else None,
            },
            checkpoint_path,
        )

    stop = dreamer.StopFlag()
    stop.install()
    accumulator = tools.MetricAccumulator()
    progress = tools.progress_bar(schedule.total_steps, counters["step"])
    step_timer = tools.Timer()
    step_timer.rate(counters["step"])
    obs, _ = env.reset(seed=config.seed + counters["episodes"])
    episode_return, episode_length = 0.0, 0
    last_log = last_checkpoint = counters["step"]
    budget = tools.parse_duration(config.time_budget) or float("inf")  # seconds; steps or budget, first wins
    started, spent_before = time.monotonic(), counters.get("elapsed", 0.0)
    try:
        while counters["step"] < schedule.total_steps and counters["elapsed"] < budget and not stop.requested:
            # ---- act
            batch = to_batch(obs)
            with torch.no_grad():
                feat = net.features(batch)
                policy = net.dist(feat)
                action = policy.sample()
                log_prob, value = policy.log_prob(action), net.value(feat)
                env_action = net.env_action(action)[0].cpu().numpy().astype(np.float32)
            obs, reward, terminated, truncated, info = env.step(env_action)
            done = terminated or truncated
            scaled = scaler(reward, done)
            if truncated and not terminated:
                scaled += cfg.gamma * value_of(obs)  # the time limit is not a terminal state
            rollout.add(batch, action, log_prob, value, scaled, done)
            episode_return += reward
            episode_length += 1
            counters["step"] += 1
            counters["elapsed"] = spent_before + time.monotonic() - started
            frames = counters["step"] * config.action_repeat

            # ---- episode end
            if done:
                counters["episodes"] += 1
                scalars = {
                    "episode_return": episode_return,
                    "episode_length": float(episode_length),
                    "episodes": float(counters["episodes"]),
                }
                scalars.update(info.get("episode_log", {}))
                logger.write(frames, scalars)
                progress.set_postfix_str(f"updates {counters['updates']}, ep {counters['episodes']}", refresh=False)
                obs, _ = env.reset(seed=config.seed + counters["episodes"])
                episode_return, episode_length = 0.0, 0

            # ---- learn
            if rollout.full:
                lr = cfg.lr * max(0.0, 1.0 - counters["updates"] / num_updates) if cfg.anneal_lr else cfg.lr
                accumulator.add(update(net, optimizer, rollout, torch.tensor(value_of(obs), device=device), cfg, lr))
                accumulator.add({"ppo_reward_scale": scaler.scale})
                counters["updates"] += 1
                progress.set_postfix_str(f"updates {counters['updates']}, ep {counters['episodes']}", refresh=False)

            # ---- log, checkpoint
            if counters["step"] - last_log >= schedule.log_every:
                scalars = accumulator.means()
                scalars.update(
                    fps=step_timer.rate(counters["step"]) * config.action_repeat, updates=float(counters["updates"])
                )
                logger.write(frames, scalars)
                last_log = counters["step"]
            if counters["step"] - last_checkpoint >= schedule.checkpoint_every:
                save_checkpoint(obs)
                last_checkpoint = counters["step"]
            progress.update(1)
    finally:
        save_checkpoint(obs)
        stop.uninstall()
        progress.close()
        logger.close()
        env.close()
    dreamer.mark_done_if_finished(logdir, counters, schedule.total_steps, budget, config)
    return dict(counters)


def main(argv: list[str] | None = None) -> int:
    """Dreamer's command line and error handling, with this file's ``train``."""
    return dreamer.main(argv, train_fn=train, description=__doc__)


if __name__ == "__main__":
    sys.exit(main())
