"""Where does one meta-head update move the policy? The trust region against the states it is measured on.

    python scripts/studies/meta_kl_where.py --checkpoint RUN/checkpoint.pt [--world neutral] [--updates 300] \
        [--seed 0] [--set meta_target_kl=0.005 meta_kl_states=0]

Trains a fresh head on ``meta_bandit.py``'s bandit (the same stream, worlds and settings: ``default``
with ``--set`` overrides) and, around every PPO update, compares the policy before and after it on the
update's own window of states (where ``meta_kl_states: 0`` measures the trust region) and on every
state of the stream. Prints the mean and largest per-update KL on each, the largest on any single
state, and the policy's entropy over the whole stream along the updates: a trust region on 32 states
bounds the move there, not elsewhere.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np
import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import meta_bandit  # noqa: E402
from planner import meta  # noqa: E402


def measure(stream: dict, cfg: dict, effect: float, updates: int, seed: int) -> np.ndarray:
    """-> ``[updates, 5]``: KL on the window (mean over its states), KL on the stream (mean, and its
    largest single state), the policy's mean and smallest entropy over the stream after the update."""
    every_state = stream["obs"]
    train = meta.train_meta_head
    rows = []

    def wrapped(head, buffer, window, *args, **kwargs):
        window_obs = buffer.obs[torch.as_tensor(buffer.rows(*window))]
        with torch.no_grad():
            before_all, before_window = head.policy(every_state), head.policy(window_obs)
        out = train(head, buffer, window, *args, **kwargs)
        with torch.no_grad():
            after_all = head.policy(every_state)
            kl_window = torch.distributions.kl_divergence(before_window, head.policy(window_obs)).mean()
            kl_all = torch.distributions.kl_divergence(before_all, after_all)
            entropy = after_all.entropy()
            rows.append(
                [
                    float(kl_window),
                    float(kl_all.mean()),
                    float(kl_all.max()),
                    float(entropy.mean()),
                    float(entropy.min()),
                ]
            )
        return out

    meta.train_meta_head = wrapped  # meta_bandit.run calls it through the module
    try:
        meta_bandit.run(stream, cfg, effect, updates, seed)
    finally:
        meta.train_meta_head = train
    return np.asarray(rows)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--checkpoint", type=pathlib.Path, help="a plan run's checkpoint.pt (default: synthetic stream)"
    )
    parser.add_argument("--world", choices=tuple(meta_bandit.WORLDS), default="neutral")
    parser.add_argument("--effect", type=float, default=None, help="nats x p^2 (default: the stream's entropy std)")
    parser.add_argument("--updates", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", help="config overrides of the default")
    args = parser.parse_args(argv)
    torch.set_flush_denormal(True)
    stream = meta_bandit.checkpoint_stream(args.checkpoint) if args.checkpoint else meta_bandit.synthetic_stream()
    effect = args.effect if args.effect is not None else float(np.std(stream["entropy"]))
    overrides = tuple(x for kv in args.set for x in (f"--{kv.split('=')[0]}", kv.split("=", 1)[1]))
    cfg = meta_bandit.planner_config("default", overrides=overrides)
    r = measure(stream, cfg, meta_bandit.WORLDS[args.world] * effect, args.updates, args.seed)
    print(
        f"{args.world}, seed {args.seed}, {len(r)} updates, meta_target_kl {cfg['meta_target_kl']}, "
        f"meta_kl_states {cfg['meta_kl_states']}, meta_kl_overshoot {cfg['meta_kl_overshoot']}:\n"
        f"  KL per update on its window: mean {r[:, 0].mean():.4f}, largest {r[:, 0].max():.4f}\n"
        f"  KL per update on the stream's {len(stream['obs'])} states: mean {r[:, 1].mean():.4f}, "
        f"largest {r[:, 1].max():.4f}; on one state, largest {r[:, 2].max():.3f}\n"
        f"  entropy over the stream (mean / smallest state) after updates "
        + ", ".join(
            f"{i + 1}: {r[i, 3]:.2f} / {r[i, 4]:.2f}"
            for i in sorted({0, len(r) // 6, len(r) // 3, len(r) * 2 // 3, len(r) - 1})
        )
    )


if __name__ == "__main__":
    main()
