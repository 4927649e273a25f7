"""Play a trained agent: N episodes with the greedy policy (or a planner, or the actor's samples), their returns and lengths.

  python scripts/evaluate.py --logdir runs/walker [--episodes 10] [--plan | --mpc | --sample] [--seed S]
                             [--video first_episode.gif] [--out eval.json] [--device cpu]

Loads the run's config.yaml and checkpoint (``dreamer.load_run``), plays ``--episodes`` episodes on
a fresh env of the run's task with the actor's mode (``--plan``: the entropy-seeking planner with the
run's trained meta-head, as ``eval_plan`` does during training; ``--mpc``: the same planner replanning
at every step, with no meta-head, on any run's weights, base Dreamer's too; ``--sample``: the actor's
samples, the policy base Dreamer trains with), and prints the mean, std, min and max
of the return and the length, and the mean of each of the suite's own episode metrics (the maze's
coverage and boxes, Crafter's achievements). ``--out`` writes all of it, per episode too, as JSON;
``--video`` writes the first episode as a GIF, scaled up (nearest-neighbour) to a size one can see: its
image observations (with the maze's map beside them), or, for a task that observes no image (a gym
task such as Pendulum), the frames the env renders itself (gymnasium's ``render_mode="rgb_array"``).
Episode i uses env seed ``S + i`` (default S: the run's seed + 10**6, the seeds of its training-time
evaluations), and torch's generator is seeded with S, so a sampling policy (``--sample``, the
planner) draws the same numbers on every call. Nothing in the logdir is changed. The policies
on one run's weights and the same env seeds ask what the planner adds at inference alone.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import gymnasium
import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import dreamer  # noqa: E402
import tools  # noqa: E402
import visualize  # noqa: E402


def video_frames(observations: list[dict[str, np.ndarray]]) -> np.ndarray:
    """``uint8 [T, H, W, 3]``: each step's ``image`` (``map`` to its right when the task has one)."""
    if not observations or "image" not in observations[0]:
        keys = sorted(observations[0]) if observations else []
        raise tools.ConfigError(f"--video needs an 'image' observation; this task observes {keys}")
    frames = []
    for obs in observations:
        parts = [obs[k] for k in ("image", "map") if k in obs and np.asarray(obs[k]).ndim == 3]
        parts = [np.repeat(p, 3, -1) if p.shape[-1] == 1 else p[..., :3] for p in parts]
        frames.append(np.concatenate(parts, axis=1))
    return np.stack(frames).astype(np.uint8)


class RenderedFrames(gymnasium.Wrapper):
    """Keeps ``env.render()`` after the reset and every step of the first episode: the video of a task
    that observes no image."""

    def __init__(self, env):
        super().__init__(env)
        self.frames: list[np.ndarray] = []
        self._episodes = 0

    def reset(self, **kwargs):
        out = self.env.reset(**kwargs)
        self._episodes += 1
        self._keep()
        return out

    def step(self, action):
        out = self.env.step(action)
        self._keep()
        return out

    def _keep(self) -> None:
        if self._episodes == 1:
            self.frames.append(np.asarray(self.env.render(), np.uint8)[..., :3])


def video_env(config, schedule, seed: int):
    """The env of ``--video``: the run's, with its ``image``; for a gym task that observes none, one that
    renders itself, wrapped in :class:`RenderedFrames`. Any other task without an image: one line."""
    import envs

    env = envs.make_env(config.task, dreamer.env_config(config, schedule, render_image=True), seed=seed)
    if "image" in env.observation_space.spaces:
        return env
    env.close()
    suite, _ = envs.split_task(config.task)
    if suite == "gym":
        env = envs.make_env(
            config.task, {**dreamer.env_config(config, schedule), "render_mode": "rgb_array"}, seed=seed
        )
        if "rgb_array" in (env.unwrapped.metadata.get("render_modes") or []):
            try:
                env.reset(seed=seed)
                env.render()
            except (ImportError, gymnasium.error.DependencyNotInstalled) as error:
                env.close()
                raise tools.ConfigError(
                    f"--video: {config.task} renders its frames with a package that is missing "
                    f"({error}); pip install -e '.[render]'"
                ) from None
            return RenderedFrames(env)
        env.close()
    raise tools.ConfigError(
        f"--video: {config.task} observes no image and its env does not render frames itself "
        f"(gym tasks do when their env supports render_mode 'rgb_array'); leave out --video"
    )


def statistics(summaries: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """``{metric: {mean, std, min, max}}`` over episodes (metrics without the ``eval_`` prefix)."""
    keys = dict.fromkeys(k for s in summaries for k in s)
    out = {}
    for key in keys:
        values = np.array([s[key] for s in summaries if key in s], dtype=np.float64)
        out[key.removeprefix("eval_")] = {
            "mean": float(values.mean()),
            "std": float(values.std()),
            "min": float(values.min()),
            "max": float(values.max()),
        }
    return out


POLICY_NAMES = {
    "greedy": "greedy actor",
    "sample": "sampled actor",
    "plan": "planner",
    "mpc": "planner replanning every step",
}


def evaluate(
    logdir: pathlib.Path,
    episodes: int,
    policy: str,
    seed: int | None,
    video: pathlib.Path | None,
    device: str,
    plan_precision: int = 32,
) -> dict:
    """``policy``: a key of :data:`POLICY_NAMES`; ``plan_precision``: the planner's (32 or 16, never
    the run's ``auto``, which chooses by timing)."""
    import envs

    plan = policy in ("plan", "mpc")
    # plan_precision auto times both precisions at the first planning call and keeps the faster, so
    # under another load the same seeds could plan in another precision: pinned, the call reproduces
    overrides = {
        "eval_plan": plan,
        "plan_precision": plan_precision,
        **({"use_plan": True, "plan_mpc": True} if policy == "mpc" else {}),
    }
    config, agent, _ = dreamer.load_run(
        logdir, device=device, overrides=overrides, need_episodes=False, planner_state=policy != "mpc"
    )
    if policy == "plan" and agent.eval_planner is None:
        raise tools.ConfigError(
            f"--plan: the run in {logdir} trained without the planner (use_plan False), so "
            f"it has no meta-head; evaluate it without --plan"
        )
    schedule = dreamer.Schedule.from_config(config)
    seed = config.seed + 10**6 if seed is None else seed
    if video:
        env = video_env(config, schedule, seed)
    else:
        env = envs.make_env(config.task, dreamer.env_config(config, schedule), seed=seed)
    observations = [] if video and not isinstance(env, RenderedFrames) else None
    torch.manual_seed(seed)
    try:
        summaries = dreamer.run_episodes(
            env,
            agent,
            episodes,
            seed=seed,
            time_limit=schedule.time_limit,
            frames=observations,
            actor_mode="sample" if policy == "sample" else "greedy",
        )
    finally:
        env.close()
    result = {
        "logdir": str(logdir),
        "task": config.task,
        "policy": POLICY_NAMES[policy],
        "episodes": episodes,
        "seed": seed,
        "plan_precision": plan_precision if plan else None,
        "summary": statistics(summaries),
        "per_episode": [{k.removeprefix("eval_"): v for k, v in s.items()} for s in summaries],
    }
    if video:
        frames = visualize.viewable(video_frames(observations) if observations is not None else np.stack(env.frames))
        video.parent.mkdir(parents=True, exist_ok=True)
        tools.atomic_write_bytes(video, tools.encode_gif(frames, fps=15.0))
        result["video"] = str(video)
    return result


def report(result: dict) -> str:
    lines = [
        f"{result['logdir']}: {result['task']}, {result['episodes']} episodes, {result['policy']}, "
        f"env seeds {result['seed']}..{result['seed'] + result['episodes'] - 1}"
    ]
    for key, s in result["summary"].items():
        lines.append(
            f"  {key:<24} mean {s['mean']:10.3f}  std {s['std']:9.3f}  min {s['min']:10.3f}  max {s['max']:10.3f}"
        )
    if "video" in result:
        lines.append(f"  video of the first episode: {result['video']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--logdir", type=pathlib.Path, required=True, help="a run directory (config.yaml, checkpoint)")
    parser.add_argument("--episodes", type=int, default=10)
    policy = parser.add_mutually_exclusive_group()
    policy.add_argument("--plan", action="store_true", help="act with the planner and the run's meta-head")
    policy.add_argument("--mpc", action="store_true", help="act with the planner replanning every step (no meta-head)")
    policy.add_argument("--sample", action="store_true", help="act with the actor's samples, not its mode")
    parser.add_argument(
        "--plan_precision",
        type=int,
        choices=(32, 16),
        default=32,
        help="the planner's precision (default 32; a run's 'auto' chooses by timing, so it is pinned)",
    )
    parser.add_argument("--seed", type=int, default=None, help="env seed of the first episode")
    parser.add_argument("--video", type=pathlib.Path, default=None, help="GIF of the first episode")
    parser.add_argument("--out", type=pathlib.Path, default=None, help="write the results as JSON")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    import envs
    from envs import gl

    torch.set_flush_denormal(True)
    try:
        policy = next((name for name in ("plan", "mpc", "sample") if getattr(args, name)), "greedy")
        result = evaluate(args.logdir, args.episodes, policy, args.seed, args.video, args.device, args.plan_precision)
    except (tools.ConfigError, envs.UnknownTaskError, gl.HeadlessGLError, ImportError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(report(result))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tools.atomic_write_bytes(args.out, json.dumps(result, indent=1).encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
