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
import replay as replay_lib  # noqa: E402
import tools  # noqa: E402
import visualize  # noqa: E402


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
    parser.add_argument(
        "--max-frames",
        type=int,
        default=visualize.EPISODE_FRAMES,
        help="episode video length from its start; 0 = the whole episode",
    )
    parser.add_argument("--fps", type=float, default=visualize.FPS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    try:
        config, agent, episodes = dreamer.load_run(args.logdir, args.device)
    except (tools.ConfigError, ImportError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    batch = replay_lib.sample_windows(
        episodes[-20:], args.batch, args.length or config.batch_length, np.random.default_rng(args.seed)
    )
    episode = episodes[args.episode]
    torch.manual_seed(args.seed)
    visuals = visualize.collect(agent, config, batch, episode, max_frames=args.max_frames or None)
    for path in write(visuals, args.out, args.fps):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
