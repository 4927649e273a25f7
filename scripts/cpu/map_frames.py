"""Draw a run's map as the world model sees it: observed frames, their reconstruction, and the open-loop
prediction, beside the truth (the picture behind diagnose.py's map errors).

    python scripts/cpu/map_frames.py runs/sizing/s6_score_at_draw --out results/cpu/sizing/s6_score_at_draw/map_frames.png

Windows of 64 steps from the newest 5 episodes (diagnose.py's defaults): the first ``--context`` (5)
steps observed, the rest imagined from the recorded actions. Each pair of rows is one window: the
truth, and the model's frame at steps 0, 4, 5, 15, 35 and 63 (each titled observed, a reconstruction
from the posterior, or imagined). ``--seed`` picks the windows and seeds the latent samples.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np
import torch

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
import dreamer  # noqa: E402
import replay as replay_lib  # noqa: E402
import tools  # noqa: E402

STEPS = (0, 4, 5, 15, 35, 63)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("logdir", type=pathlib.Path)
    parser.add_argument("--out", type=pathlib.Path, required=True)
    parser.add_argument("--key", default="map")
    parser.add_argument("--windows", type=int, default=4)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--context", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_flush_denormal(True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        _, agent, episodes = dreamer.load_run(args.logdir)
    except tools.ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    length = max(STEPS) + 1
    batch = replay_lib.sample_windows(
        episodes[-args.episodes :], args.windows, length, np.random.default_rng(args.seed)
    )
    decoded = agent.world_model.heads["decoder"].cnn_shapes
    if batch is None or args.key not in decoded:
        print(
            f"error: {args.logdir} has no {length}-step windows of a decoded image key {args.key!r} "
            f"(decoded: {', '.join(decoded) or 'none'})",
            file=sys.stderr,
        )
        return 1
    torch.manual_seed(args.seed)
    with torch.no_grad():
        data = agent.world_model.preprocess(agent.to_tensors(batch))
        predicted = agent.world_model.open_loop(data, args.context)[args.key].clamp(0, 1).numpy()
    truth = data[args.key].numpy()
    fig, axes = plt.subplots(2 * args.windows, len(STEPS), figsize=(1.6 * len(STEPS), 3.3 * args.windows))
    for window in range(args.windows):
        for column, step in enumerate(STEPS):
            kind = "observed" if step < args.context else "imagined"
            for row, (frames, what) in enumerate(((truth, "truth"), (predicted, f"model ({kind})"))):
                ax = axes[2 * window + row][column]
                ax.imshow(frames[window, step], interpolation="nearest")
                ax.set_title(f"{what}, t={step}", fontsize=7)
                ax.set_xticks([])
                ax.set_yticks([])
    fig.suptitle(f"{args.logdir.name}: {args.key}, {args.context} steps observed, then imagined", fontsize=9)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
