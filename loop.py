"""The training loop: a run from its first step (or its checkpoint) to its last, phase by phase.

    loop.train(config)    # what ``python dreamer.py --configs ...`` runs

:class:`TrainingLoop` holds one run; each phase of a policy step is one method (act, step the env,
end an episode, learn, log, videos, evaluate, checkpoint), each with the fault handling of what it
guards. Beside it: the :class:`Schedule` of counts in policy steps, the episode helpers, the
evaluation episodes (:func:`run_episodes`) and the keys environments read (:func:`env_config`).
Rerunning on the same logdir resumes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import pathlib
import re
import signal
import sys
import time
from typing import Any, Mapping

import numpy as np
import torch

import agent as agent_lib
import checkpoints
import configuration
import exploration
import logs
import machine
from planner import precision as planner_precision
import replay as replay_lib
import storage
import visualize

Dreamer = agent_lib.Dreamer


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
    updates_per_step: float  # train_ratio / (batch_size * batch_length)
    video_every: int = 0  # 0 = no videos (visualize.py)

    def explores(self, step: int) -> bool:
        """Whether policy step ``step`` acts with ``expl_behavior`` (else the task actor): before
        ``expl_until``, or always when it is 0."""
        return self.expl_until == 0 or step < self.expl_until

    @classmethod
    def from_config(cls, config) -> "Schedule":
        repeat = config.action_repeat
        steps = lambda frames: max(1, int(frames) // repeat)
        return cls(
            total_steps=steps(config.steps),
            eval_every=steps(config.eval_every),
            log_every=steps(config.log_every),
            checkpoint_every=steps(config.checkpoint_every),
            time_limit=steps(config.time_limit),
            expl_until=int(config.expl_until) // repeat,
            prefill=int(config.prefill),
            updates_per_step=config.train_ratio / (config.batch_size * config.batch_length),
            video_every=int(config.video_every) // repeat,
        )


# --------------------------------------------------------------------------- episodes


STEP_KEYS = ("action", "reward", "is_first", "is_last", "is_terminal")  # what a step stores beside its observation


def drop_stale_keys(episodes: list[dict[str, np.ndarray]], observation_space) -> list[dict[str, np.ndarray]]:
    """Episodes on disk without the observation keys the env no longer has (with one warning): a
    dmc_proprio run written before DMC stopped rendering unread pixels stored an ``image`` its resumed
    env does not produce, and the replay refuses steps whose keys differ."""
    keep = set(observation_space.spaces) | set(STEP_KEYS) | set(replay_lib.EPISODE_ONLY_KEYS)
    stale = sorted({k for episode in episodes for k in episode} - keep)
    if not stale:
        return episodes
    print(
        f"warning: the replay episodes on disk hold {', '.join(stale)}, which this env does not observe; "
        f"left out of the replay (the files keep them)",
        file=sys.stderr,
    )
    return [{k: v for k, v in episode.items() if k in keep} for episode in episodes]


def empty_step(obs, action_dim: int) -> dict[str, np.ndarray]:
    return {
        **{k: np.asarray(v) for k, v in obs.items()},
        "action": np.zeros(action_dim, np.float32),
        "reward": np.float32(0.0),
        "is_first": np.float32(1.0),
        "is_last": np.float32(0.0),
        "is_terminal": np.float32(0.0),
    }


def stack_episode(steps: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    episode = {k: np.stack([s[k] for s in steps]) for k in steps[0] if k != visualize.REPLAN_KEY}
    if any(visualize.REPLAN_KEY in s for s in steps):  # planning steps: 1 where the planner made a new plan
        episode[visualize.REPLAN_KEY] = np.array([s.get(visualize.REPLAN_KEY, 0.0) for s in steps], np.float32)
    return episode


def run_episodes(
    env,
    agent: Dreamer,
    episodes: int,
    seed: int,
    time_limit: int,
    should_stop=lambda: False,
    frames: list | None = None,
    actor_mode: str = "greedy",
) -> list[dict[str, float]] | None:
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


def env_config(
    config, schedule: Schedule, render_image: bool | None = None, bsuite_csv_dir: pathlib.Path | None = None
) -> dict[str, Any]:
    """The keys ``envs.make_env`` reads. ``render_image`` None: DMC renders its ``image`` only when
    the encoder or decoder selects it (a dmc_proprio run skips the ~60 ms a frame of software GL);
    True forces it (``scripts/evaluate.py --video`` of a proprio run). ``bsuite_csv_dir``: where a
    bsuite env writes bsuite's own CSV log (the training env's, ``<logdir>/bsuite``)."""
    if render_image is None:
        render_image = any(re.match(keys, "image") for keys in (config.encoder.cnn_keys, config.decoder.cnn_keys))
    return {
        "size": list(config.size),
        "action_repeat": config.action_repeat,
        "time_limit": schedule.time_limit,
        "camera": config.camera,
        "render_fast": config.render_fast,
        "render_image": bool(render_image),
        "proprio": config.encoder.mlp_keys != "$^" or config.decoder.mlp_keys != "$^",
        "crafter": config.crafter.to_dict(),
        "maze": config.maze.to_dict(),
        "bsuite_csv_dir": None if bsuite_csv_dir is None else str(bsuite_csv_dir),
    }


_LEAKED: list[np.ndarray] = []


def _memory_test_hook() -> None:
    """Tests only: with ``DREAMER_TEST_LEAK_MB`` set, keep that many more MB alive at every log (a
    synthetic leak for the memory warning's test)."""
    megabytes = float(os.environ.get("DREAMER_TEST_LEAK_MB", 0) or 0)
    if megabytes > 0:
        _LEAKED.append(np.ones(int(megabytes * 2**20), np.uint8))  # written, so resident


def train(config) -> dict[str, Any]:
    """Train (or resume) the run in ``config.logdir``; returns the final counters."""
    import envs  # imported here so that `--help` and config errors need no simulator

    if not config.logdir:
        raise configuration.ConfigError("no logdir: pass --logdir runs/NAME (an existing logdir resumes)")
    logdir = pathlib.Path(config.logdir).expanduser()
    logdir.mkdir(parents=True, exist_ok=True)
    lock = storage.LogdirLock(logdir)  # one run per logdir
    # launched by the runner (a retry or rerun): the run it replaces may still be checkpointing
    lock.acquire(wait=120.0 if os.environ.get(machine.PARENT_PID_ENV) else 0.0)
    try:
        return TrainingLoop(config, logdir, envs).run()
    finally:
        lock.release()


class TrainingLoop:
    """One run's training, phase by phase. ``TrainingLoop(config, logdir, envs).run()`` -> final counters.

    Set up (:meth:`_build`, :meth:`_resume`, :meth:`_open_logs`), then per policy step:
    :meth:`act` (random prefill, the planner or the actor), :meth:`step_env` (a failing env step ends
    the episode and rebuilds the env), :meth:`end_episode` (saved to disk, logged), :meth:`learn`
    (``train_ratio`` scheduling; non-finite updates skipped, too many in a row stop the run),
    :meth:`log` (scalars, memory), :meth:`videos`, :meth:`evaluate`, :meth:`checkpoint`; and on the way
    out, whatever ended the loop, a last checkpoint (:meth:`_close`). A full disk stops the run with
    one line; SIGTERM/SIGINT stop it after the current step (:class:`StopFlag`).
    """

    def __init__(self, config, logdir: pathlib.Path, envs):
        self.envs, self.logdir = envs, logdir
        for directory in (logdir, logdir / "train_eps"):  # temp files of writes a kill interrupted
            if directory.exists():
                storage.remove_stale_temp_files(directory)
        self._build(config)
        self._resume()
        self._open_logs()

    # ------------------------------------------------------------------ setup

    def _build(self, config) -> None:
        """The env, the config fitted to it (saved as resolved), the agent and the replay from disk."""
        logdir = self.logdir
        self.previous_config = (
            configuration.read_blocks(logdir / "config.yaml") if (logdir / "config.yaml").exists() else None
        )
        self.device = machine.resolve_device(config.device)
        machine.set_deterministic(config.deterministic_run)
        self.schedule = Schedule.from_config(config)
        machine.set_seed(config.seed)
        self.env = self.envs.make_env(
            config.task, env_config(config, self.schedule, bsuite_csv_dir=logdir / "bsuite"), seed=config.seed
        )
        config, changes = agent_lib.fit_to_env(
            config,
            {k: tuple(v.shape) for k, v in self.env.observation_space.spaces.items()},
            bool(getattr(self.env.action_space, "discrete", False)),
        )
        for line in changes:
            print(line, file=sys.stderr)
        configuration.save_config(
            config, logdir / "config.yaml"
        )  # as resolved: analysis and resumes rebuild the same agent
        self.config = config
        self.agent = agent_lib.Dreamer(self.env.observation_space, self.env.action_space, config, self.device)
        self.replay = replay_lib.Replay(config.dataset_size)
        self.episode_dir = logdir / "train_eps"
        self.loaded = drop_stale_keys(
            replay_lib.load_episodes(self.episode_dir, config.dataset_size), self.env.observation_space
        )
        for episode in self.loaded:
            self.replay.add_episode(episode)
        self.sample_rng = np.random.default_rng(config.seed)
        # An episode file holds its first observation and one entry per env step.
        self.counters = {
            "step": sum(len(e["reward"]) - 1 for e in self.loaded),
            "updates": 0,
            "episodes": len(self.loaded),
            "train_credit": 0.0,
            "pretrain_done": 0,
            "elapsed": 0.0,  # elapsed: training seconds, all starts
            "nonfinite_updates": 0,
            "env_errors": 0,
        }

    def _resume(self) -> None:
        """The checkpoint, when there is one: counters, weights, RNGs, the env's state."""
        config, counters = self.config, self.counters
        self.checkpoint_path = self.logdir / checkpoints.CHECKPOINT
        used = checkpoints.load_checkpoint(
            self.checkpoint_path, self.agent, counters, self.sample_rng, self.env, self.previous_config, config
        )
        if used is None:
            return
        if counters.pop("pretrained", False) and not counters["pretrain_done"]:  # a checkpoint from before the counter
            counters["pretrain_done"] = config.pretrain
        checkpoints.trim_metrics(self.logdir / "metrics.jsonl", counters["step"] * config.action_repeat)
        print(
            f"Resuming {self.logdir} at step {counters['step']} from {used.name} ({len(self.loaded)} episodes, "
            f"{len(self.replay)} replay steps)",
            file=sys.stderr,
        )
        if counters["step"] > 0 and not self.loaded:  # the prefill is behind the counter: it will not run again
            print(
                f"warning: {used.name} is at step {counters['step']} but {self.episode_dir} holds no episodes (the "
                f"replay was removed or moved): training goes on from new episodes alone, without a prefill. "
                f"To start over, delete {self.checkpoint_path} too, or use a new --logdir",
                file=sys.stderr,
            )

    def _open_logs(self) -> None:
        """The machine record, the logger, the precision lines, and the loop's clocks and meters."""
        config, counters, agent, device = self.config, self.counters, self.agent, self.device
        frames = counters["step"] * config.action_repeat
        # The machine of this start, beside the run's clock: the wall time of each start is read against it.
        machine.append_machine_record(self.logdir, device, step=frames, elapsed_seconds=round(counters["elapsed"], 1))
        # TensorBoard drops events at and after purge_step: those a crash logged past the checkpoint.
        self.logger = logs.Logger(self.logdir, purge_step=frames + 1 if counters["step"] else None)
        if agent.plan_precision is not None:  # plan_precision auto: say what it chose, once, and log it
            print(f"plan_precision auto -> {agent.plan_precision[1]}", file=sys.stderr)
            self.logger.write(frames, {"plan_precision": float(agent.plan_precision[0])})
        if device.type == "cpu":  # the update's precision: said once; logged when auto chose it (as plan_precision)
            print(f"cpu_precision {config.cpu_precision} -> {agent.cpu_precision_reason}", file=sys.stderr)
            if config.cpu_precision == "auto":
                self.logger.write(frames, {"cpu_precision": float(agent.cpu_precision)})
        if device.type == "cpu" and config.cpu_precision == 16 and not planner_precision.native_bf16(device)[0]:
            print(
                f"warning: cpu_precision 16 on a CPU without native bf16: {planner_precision.native_bf16(device)[1]}; "
                f"its updates are emulated and likely slower than fp32 (cpu_precision 32)",
                file=sys.stderr,
            )
        schedule = self.schedule
        self.stop = StopFlag()
        self.accumulator = logs.MetricAccumulator()
        self.progress = logs.progress_bar(schedule.total_steps, counters["step"])
        self.step_timer, self.update_timer = logs.Timer(), logs.Timer()
        self.budget = configuration.parse_duration(config.time_budget) or float(
            "inf"
        )  # seconds; steps or budget, first wins
        self.eta = logs.RunEta(
            schedule.total_steps, schedule.prefill, schedule.updates_per_step, config.pretrain, budget=self.budget
        )
        self.memory_watch = machine.MemoryWatch(config.memory_warn_factor)
        self.peaks = machine.PeakByPhase()
        self.eta_printed = False
        self.step_timer.rate(counters["step"]), self.update_timer.rate(counters["updates"])
        self.random_policy = exploration.Random(self.env.action_space)
        self.eval_env = None
        self.nonfinite_in_a_row = 0

    def save_checkpoint(self) -> bool:
        return checkpoints.write_checkpoint(self.checkpoint_path, self.agent, self.counters, self.sample_rng, self.env)

    # ------------------------------------------------------------------ the env

    def rebuild_env(self, env):
        with contextlib.suppress(Exception):
            env.close()
        config = self.config
        return self.envs.make_env(
            config.task, env_config(config, self.schedule), seed=config.seed + self.counters["env_errors"]
        )

    def reset_env(self, env):
        """Reset ``env``; a failing reset rebuilds it (3 tries) -> ``(env, first observation)``."""
        for _ in range(3):
            try:
                return env, env.reset(seed=self.config.seed + self.counters["episodes"])[0]
            except Exception as error:  # a simulator fault: count it, rebuild, try again
                self.counters["env_errors"] += 1
                last = error
                env = self.rebuild_env(env)
        raise configuration.RunError(
            f"the {self.config.task} env fails on every reset ({type(last).__name__}: {last}); "
            f"the run stops (checkpoint written)"
        )

    def _new_episode(self) -> None:
        self.env, self.obs = self.reset_env(self.env)
        self.current = [empty_step(self.obs, self.agent.action_dim)]
        self.state, self.episode_return = None, 0.0

    # ------------------------------------------------------------------ the phases of a step

    def act(self):
        """The action of this step -> ``(posterior or None during the prefill, action [1, A])``."""
        agent, schedule, counters = self.agent, self.schedule, self.counters
        if counters["step"] < schedule.prefill:
            return None, self.random_policy.act(torch.zeros(1, 1))
        post, prior, embed = agent.observe(self.obs, self.state, is_first=len(self.current) == 1)
        if agent.planner is None:
            return post, agent.act(post, "explore" if schedule.explores(counters["step"]) else "sample")
        # A resumed run restarts its episode; so does the planner's plan.
        action = agent.plan(
            agent.planner,
            post,
            prior,
            embed,
            len(self.current) - 1,
            schedule.time_limit,
            explore=schedule.explores(counters["step"]),
        )
        # act() just made a new plan iff it executed that plan's first action (plan_pos 1).
        self.current[-1][visualize.REPLAN_KEY] = np.float32(agent.planner.plan_pos == 1)
        return post, action

    def step_env(self, post, action, action_np: np.ndarray) -> tuple[bool, dict] | None:
        """One env step, stored in the replay and the episode -> ``(done, info)``; None when the env
        failed (the episode so far is saved as truncated, the env rebuilt, a new episode begun)."""
        config, counters, agent = self.config, self.counters, self.agent
        try:
            self.obs, reward, terminated, truncated, info = self.env.step(action_np)
        except Exception as error:  # a simulator fault ends the episode as truncated; the env is rebuilt
            counters["env_errors"] += 1
            print(
                f"warning: {config.task} env step failed ({type(error).__name__}: {error}); the episode ends "
                f"here ({len(self.current) - 1} steps kept) and the env is rebuilt",
                file=sys.stderr,
            )
            if post is not None and agent.planner is not None:
                agent.planner.record(0.0, True)
                agent.planner.episode_metrics()
            if len(self.current) > 1:
                self.current[-1] = dict(self.current[-1], is_last=np.float32(1.0))
                replay_lib.save_episode(self.episode_dir, stack_episode(self.current))
                counters["episodes"] += 1
            self.env = self.rebuild_env(self.env)
            self._new_episode()
            return None
        done = terminated or truncated
        self.state = (post, action) if post is not None else None
        if post is not None and agent.planner is not None:
            agent.planner.record(reward, done)
            self.accumulator.add(
                agent.planner.maybe_train(counters["step"] + 1, should_stop=lambda: self.stop.requested)
            )
        step = {
            **{k: np.asarray(v) for k, v in self.obs.items()},
            "action": action_np,
            "reward": np.float32(reward),
            "is_first": np.float32(0.0),
            "is_last": np.float32(done),
            "is_terminal": np.float32(terminated),
        }
        if len(self.current) == 1:
            self.replay.add(self.current[0])
        self.replay.add(step)
        self.current.append(step)
        self.episode_return += reward
        counters["step"] += 1
        counters["elapsed"] = self.spent_before + time.monotonic() - self.started
        return done, info

    def end_episode(self, info: dict, post) -> None:
        """The finished episode to disk (and to the videos), its scalars logged, a new one begun."""
        episode = stack_episode(self.current)
        replay_lib.save_episode(self.episode_dir, episode)
        self.last_episode = episode if self.schedule.video_every else None
        self.counters["episodes"] += 1
        scalars = {
            "episode_return": self.episode_return,
            "episode_length": float(len(self.current) - 1),
            "episodes": float(self.counters["episodes"]),
        }
        scalars.update(info.get("episode_log", {}))
        if self.agent.planner is not None and post is not None:
            scalars.update(self.agent.planner.episode_metrics())
        self.logger.write(self.counters["step"] * self.config.action_repeat, scalars)
        self._new_episode()

    def learn(self) -> float:
        """The updates this step is owed (``train_ratio``; the pretrain burst once) -> their seconds.
        A stop request between updates leaves the rest to the resumed run; a non-finite update is
        skipped, and ``max_nonfinite_updates`` of them in a row stop the run."""
        config, counters, schedule = self.config, self.counters, self.schedule
        if counters["step"] < schedule.prefill or len(self.replay) < config.batch_length:
            return 0.0
        pretraining = counters["pretrain_done"] < config.pretrain  # a counter: a resumed run does the rest
        if pretraining:
            updates = config.pretrain - counters["pretrain_done"]
            print(f"pretraining: {updates} updates", file=sys.stderr, flush=True)
        else:
            counters["train_credit"] += schedule.updates_per_step
            updates = int(counters["train_credit"])
            counters["train_credit"] -= updates
        update_seconds = 0.0
        for done_updates in range(updates):
            update_started = time.perf_counter()
            if self.stop.requested:  # between updates; what is left waits for the resumed run
                if not pretraining:
                    counters["train_credit"] += updates - done_updates
                break
            metrics = self.agent.update(self.replay.sample(config.batch_size, config.batch_length, self.sample_rng))
            if bool(metrics.pop("nonfinite")):  # skipped: parameters and optimiser state untouched
                counters["nonfinite_updates"] += 1
                self.nonfinite_in_a_row += 1
                if self.nonfinite_in_a_row >= config.max_nonfinite_updates:
                    raise configuration.RunError(
                        f"{self.nonfinite_in_a_row} updates in a row had a non-finite loss or gradient (all "
                        f"skipped); the run stops with its last finite checkpoint. Lower the learning "
                        f"rates or check the data"
                    )
            else:
                self.nonfinite_in_a_row = 0
                self.accumulator.add(metrics)
            counters["updates"] += 1
            counters["pretrain_done"] += int(pretraining)
            seconds = time.perf_counter() - update_started
            update_seconds += seconds
            self.eta.add_update(seconds)
        return update_seconds

    # ------------------------------------------------------------------ every so many steps

    def log(self) -> None:
        """Every ``log_every``: the means since the last log, the planner's, throughput and memory."""
        config, counters = self.config, self.counters
        if counters["step"] - self.last_log < self.schedule.log_every:
            return
        scalars = self.accumulator.means()
        if self.agent.planner is not None:
            scalars.update(self.agent.planner.log_metrics())
        scalars.update(
            fps=self.step_timer.rate(counters["step"]) * config.action_repeat,
            updates_per_second=self.update_timer.rate(counters["updates"]),
            updates=float(counters["updates"]),
            replay_steps=float(len(self.replay)),
            nonfinite_updates=float(counters["nonfinite_updates"]),
            env_errors=float(counters["env_errors"]),
            elapsed_seconds=counters["elapsed"],
        )  # training wall time, all starts
        _memory_test_hook()
        rss = machine.resident_memory_bytes()
        scalars.update(memory_rss_gib=rss / 2**30, replay_gib=self.replay.nbytes / 2**30, **self.peaks.metrics())
        if counters["step"] >= self.schedule.prefill:
            warning = self.memory_watch.check(rss, self.replay.nbytes, counters["step"])
            if warning:
                self.progress.write(warning, file=sys.stderr)
        self.logger.write(counters["step"] * config.action_repeat, scalars)
        self.last_log = counters["step"]

    def videos(self) -> None:
        """Every ``video_every`` (0: never): open-loop and episode videos to TensorBoard (visualize.py)."""
        config, counters, schedule = self.config, self.counters, self.schedule
        if not (
            schedule.video_every
            and counters["step"] - self.last_video >= schedule.video_every
            and counters["step"] >= schedule.prefill
            and len(self.replay) >= config.batch_length
        ):
            return
        video_rng = np.random.default_rng([config.seed, counters["step"]])  # sample_rng stays untouched
        visualize.log_run(
            self.logger,
            counters["step"] * config.action_repeat,
            self.agent,
            config,
            self.replay.sample(config.video_batch, config.batch_length, video_rng),
            self.last_episode,
        )
        self.last_video = counters["step"]

    def evaluate(self) -> None:
        """Every ``eval_every``: ``eval_episode_num`` episodes on an env of its own (a stop request abandons them)."""
        config, counters, schedule = self.config, self.counters, self.schedule
        if counters["step"] - self.last_eval < schedule.eval_every:
            return
        self.eval_env = self.eval_env or self.envs.make_env(
            config.task, env_config(config, schedule), seed=config.seed + 10**6
        )
        summaries = run_episodes(
            self.eval_env,
            self.agent,
            config.eval_episode_num,
            seed=config.seed + 10**6 + counters["step"],
            time_limit=schedule.time_limit,
            should_stop=lambda: self.stop.requested,
        )
        if summaries:  # None: a stop request abandoned the evaluation
            keys = dict.fromkeys(k for summary in summaries for k in summary)
            self.logger.write(
                counters["step"] * config.action_repeat,
                {k: float(np.mean([s[k] for s in summaries if k in s])) for k in keys},
            )
        self.last_eval = counters["step"]

    def checkpoint(self) -> None:
        """Every ``checkpoint_every``: the checkpoint (atomically; the previous one kept as ``.prev``)."""
        if self.counters["step"] - self.last_checkpoint >= self.schedule.checkpoint_every:
            self.save_checkpoint()
            self.last_checkpoint = self.counters["step"]

    def report(self, tick: float, update_seconds: float, post) -> None:
        """The progress bar, and the run's estimated wall time once enough steps and updates are timed."""
        counters = self.counters
        if post is not None:  # a policy step: its cost without its updates
            self.eta.add_step(time.perf_counter() - tick - update_seconds)
        if not self.eta_printed and self.eta.known(min_updates=20, min_steps=10):
            self.progress.write(
                self.eta.summary(self.device.type, counters["step"], counters["pretrain_done"], counters["elapsed"]),
                file=sys.stderr,
            )
            self.eta_printed = True
        self.progress.update(1)
        self.progress.set_postfix_str(
            f"updates {counters['updates']}, ep {counters['episodes']}, "
            f"{self.eta.postfix(counters['step'], counters['pretrain_done'], counters['elapsed'])}",
            refresh=False,
        )

    # ------------------------------------------------------------------ the run

    def running(self) -> bool:
        counters = self.counters
        return (
            counters["step"] < self.schedule.total_steps
            and counters["elapsed"] < self.budget
            and not self.stop.requested
        )

    def run(self) -> dict[str, Any]:
        """Train until the steps, the time budget or a stop request; always leave a checkpoint."""
        self.stop.install()
        self._new_episode()
        self.last_log = self.last_eval = self.last_checkpoint = self.last_video = self.counters["step"]
        self.last_episode = None  # the latest finished training episode, kept for the videos (video_every > 0)
        self.started, self.spent_before = time.monotonic(), self.counters["elapsed"]
        peaks = self.peaks  # which phase raises the peak resident memory (~11 us a mark)
        run_error = None
        try:
            while self.running():
                tick = time.perf_counter()
                post, action = self.act()
                peaks.mark("act")
                stepped = self.step_env(post, action, action[0].cpu().numpy().astype(np.float32))
                peaks.mark("env_step")  # the env, and the replay storing the step
                if stepped is None:  # the env failed: a new episode has begun
                    continue
                done, info = stepped
                if done:
                    self.end_episode(info, post)
                    peaks.mark("episode_end")
                update_seconds = self.learn()
                peaks.mark("learn")
                self.log()
                peaks.mark("log")
                self.videos()
                peaks.mark("videos")
                self.evaluate()
                peaks.mark("evaluate")
                self.checkpoint()
                peaks.mark("checkpoint")
                self.report(tick, update_seconds, post)
        except OSError as error:
            if not storage.is_disk_full(error):
                raise
            run_error = disk_full(error)
        finally:
            run_error = self._close(run_error)
        if run_error is not None:
            raise run_error
        return self._finish()

    def _close(self, run_error):
        """The last checkpoint, whatever ended the loop, and every file and env closed -> the run's error."""
        try:
            self.save_checkpoint()
        except OSError as error:
            if not storage.is_disk_full(error):
                raise
            run_error = run_error or disk_full(error)
        finally:
            self.stop.uninstall()
            self.progress.close()
            self.logger.close()
            self.env.close()
            if self.eval_env is not None:
                self.eval_env.close()
        return run_error

    def _finish(self) -> dict[str, Any]:
        config, counters = self.config, self.counters
        if self.stop.requested:
            print(
                f"stopped at step {counters['step']} ({counters['step'] * config.action_repeat} frames, "
                f"{counters['updates']} updates); checkpoint written to {self.checkpoint_path}; rerun the same "
                f"command to resume",
                file=sys.stderr,
            )
        mark_done_if_finished(self.logdir, counters, self.schedule.total_steps, self.budget, config)
        return dict(counters)


def disk_full(error: OSError) -> "configuration.RunError":
    return configuration.RunError(
        f"disk full while writing {error.filename or 'a file'}: the files written before are "
        f"intact (writes are atomic); free space and rerun the same command to resume"
    )


def mark_done_if_finished(
    logdir: pathlib.Path, counters: Mapping[str, Any], total_steps: int, budget: float, config
) -> None:
    """Write ``done.json`` when the run reached its steps or its time budget (not when it was stopped)."""
    if counters["step"] >= total_steps or counters["elapsed"] >= budget:
        storage.write_done_marker(
            logdir,
            frames=counters["step"] * config.action_repeat,
            steps=config.steps,
            elapsed_s=counters["elapsed"],
            time_budget=config.time_budget,
            reason="steps" if counters["step"] >= total_steps else "time_budget",
        )
