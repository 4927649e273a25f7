"""Write a run's TensorBoard videos and images (visualize.py) as GIF and PNG files.

    python scripts/render_videos.py runs/maze_porosity_small/maze_p0.4/maze/plan/0 --out results/small/videos

Loads the run's config.yaml, its checkpoint (the final weights; ``.prev`` if the newest cannot be
read) and its episodes (``train_eps/``), then writes to ``--out``:

* ``openloop_<key>.gif``: ``--batch`` windows of ``batch_length`` steps from the newest episodes,
  5 observed, the rest imagined (rows truth / prediction / error);
* ``plan_candidates.gif`` (runs with the planner): the best and the lowest-scoring candidate from
  the posterior at the end of the first window, with their predicted reward and entropy;
* ``episode_video.gif``: the chosen episode (``--episode``, default the newest) with its replans
  framed in orange (planning runs store them per step), the prior entropy under it;
* ``episode_prior_entropy.png`` and, for the maze, ``episode_first_visit.png``.

Everything runs on the CPU by default (``--device``); nothing is trained or written to the run.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import dreamer  # noqa: E402
import envs  # noqa: E402
import replay as replay_lib  # noqa: E402
import tools  # noqa: E402
import visualize  # noqa: E402


def _merge(base: dict, override: dict) -> dict:
    out = dict(base)
    for key, value in override.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def load_run(logdir: pathlib.Path, device: str = "cpu"):
    """A run directory -> ``(config, agent with the checkpoint's weights, episodes oldest first)``.
    Keys the run's config.yaml predates take today's defaults."""
    logdir = pathlib.Path(logdir)
    for needed in ("config.yaml", dreamer.CHECKPOINT):
        if not (logdir / needed).exists():
            raise tools.ConfigError(f"{logdir} has no {needed}: is it a run directory (runs/.../<seed>)?")
    config = tools.Config(_merge(tools.load_config([], []).to_dict(), tools.read_blocks(logdir / "config.yaml")))
    schedule = dreamer.Schedule.from_config(config)
    env = envs.make_env(config.task, dreamer.env_config(config, schedule), seed=config.seed)
    agent = dreamer.Dreamer(env.observation_space, env.action_space, config, torch.device(device))
    env.close()
    _, checkpoint = dreamer.read_checkpoint(logdir / dreamer.CHECKPOINT, agent.device)
    agent.load_state_dict(checkpoint["agent"])
    agent.load_planner_state(checkpoint.get("planner"))
    agent.eval()
    episodes = replay_lib.load_episodes(logdir / "train_eps")
    if not episodes:
        raise tools.ConfigError(f"{logdir}/train_eps holds no episodes")
    return config, agent, episodes


def windows(episodes, count: int, length: int, rng: np.random.Generator) -> dict[str, np.ndarray] | None:
    """``count`` windows of ``length`` steps from the newest episodes long enough -> ``{key: [B, T, ...]}``
    (episode-only keys left out), or None when no episode is that long."""
    long_enough = [e for e in episodes[-20:] if len(e["reward"]) >= length]
    if not long_enough:
        return None
    picks = []
    for _ in range(count):
        episode = long_enough[rng.integers(len(long_enough))]
        start = rng.integers(0, len(episode["reward"]) - length + 1)
        picks.append({k: v[start:start + length] for k, v in episode.items()
                      if k not in replay_lib.EPISODE_ONLY_KEYS})
    return {k: np.stack([p[k] for p in picks]) for k in picks[0]}


def write(visuals, out: pathlib.Path, fps: float) -> list[pathlib.Path]:
    from PIL import Image

    out.mkdir(parents=True, exist_ok=True)
    written = []
    for tag, frames in visuals["videos"].items():
        path = out / f"{tag.replace('/', '_')}.gif"
        tools.atomic_write_bytes(path, tools.encode_gif(frames, fps))
        written.append(path)
    for tag, image in visuals["images"].items():
        path = out / f"{tag.replace('/', '_')}.png"
        Image.fromarray(image).save(path)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("logdir", type=pathlib.Path)
    parser.add_argument("--out", type=pathlib.Path, required=True)
    parser.add_argument("--batch", type=int, default=4, help="open-loop windows side by side")
    parser.add_argument("--length", type=int, default=None, help="window length (default: the run's batch_length)")
    parser.add_argument("--episode", type=int, default=-1, help="which episode (python index, oldest first)")
    parser.add_argument("--max-frames", type=int, default=visualize.EPISODE_FRAMES,
                        help="episode video length from its start; 0 = the whole episode")
    parser.add_argument("--fps", type=float, default=visualize.FPS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    try:
        config, agent, episodes = load_run(args.logdir, args.device)
    except (tools.ConfigError, ImportError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    batch = windows(episodes, args.batch, args.length or config.batch_length, np.random.default_rng(args.seed))
    episode = episodes[args.episode]
    torch.manual_seed(args.seed)
    visuals = visualize.collect(agent, config, batch, episode, max_frames=args.max_frames or None)
    for path in write(visuals, args.out, args.fps):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
