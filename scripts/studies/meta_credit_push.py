"""Where the meta policy's advantages push the choice, update by update, on a known-answer bandit.

    python scripts/studies/meta_credit_push.py --checkpoint STREAM.pt [--world commit] [--updates 120] \\
        [--blocks 6] [--set gamma=0.9 meta_advantage=gae meta_target_kl=0.02]

Runs ``meta_bandit.run`` (a fresh meta-head trained as the planner trains it, on a plan run's stored
stream with ``effect x p^2`` nats added where the ``--world`` says) and, at every PPO update, reads the
advantages ``train_meta_head`` computed and the meta rewards they came from. For each it prints, per block
of updates, the push ``mean(A_norm x (p^2 - E p^2))`` over the update's window (A standardised over the
window, as ``ppo_update`` does; negative points toward p = 0, positive toward p = 1) with its t statistic,
the same for the window's meta rewards alone, and the std over the window of GAE's advantage minus the
meta reward: the critic's share (``gamma V(s') - V(s)`` at lambda 0; not used under ``meta_advantage:
reward``, whose advantage is the meta reward itself).
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np
import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import meta_bandit  # noqa: E402
from planner import meta, ppo  # noqa: E402


def push(values: np.ndarray, p2: np.ndarray) -> float:
    """``mean(standardised values x (p2 - mean p2))`` over one window."""
    values = (values - values.mean()) / (values.std() + 1e-8)
    return float(np.mean(values * (p2 - p2.mean())))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=pathlib.Path, required=True, help="a plan run's checkpoint.pt")
    parser.add_argument("--world", choices=tuple(meta_bandit.WORLDS), default="commit")
    parser.add_argument("--effect", type=float, default=1.54, help="nats x p^2")
    parser.add_argument("--updates", type=int, default=120)
    parser.add_argument("--blocks", type=int, default=6, help="rows of the printed table")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", help="config overrides")
    args = parser.parse_args(argv)
    torch.set_flush_denormal(True)
    overrides = tuple(x for kv in args.set for x in (f"--{kv.split('=')[0]}", kv.split("=", 1)[1]))
    cfg = meta_bandit.planner_config("default", overrides=overrides)
    stream = meta_bandit.checkpoint_stream(args.checkpoint)
    quant_values = meta.meta_values(cfg["meta_action_quant"]).numpy() ** 2

    seen: dict = {}
    gae, train = ppo.gae, meta.train_meta_head

    def recording_gae(rewards, values, next_values, done, gamma, lmbda):
        advantages, returns = gae(rewards, values, next_values, done, gamma, lmbda)
        seen.update(rewards=rewards.double().numpy(), advantages=advantages.double().numpy())
        return advantages, returns

    rows = []

    def recording_train(head, buffer, window, *rest, **options):
        metrics = train(head, buffer, window, *rest, **options)
        p2 = quant_values[buffer.action[buffer.rows(*window)].astype(int)]
        used = seen["rewards"] if options.get("advantage") == "reward" else seen["advantages"]
        rows.append((push(used, p2), push(seen["rewards"], p2), float((seen["advantages"] - seen["rewards"]).std())))
        return metrics

    ppo.gae, meta.train_meta_head = recording_gae, recording_train  # meta_bandit.run calls them through the modules
    try:
        record = meta_bandit.run(stream, cfg, meta_bandit.WORLDS[args.world] * args.effect, args.updates, args.seed)
    finally:
        ppo.gae, meta.train_meta_head = gae, train
    pushes = np.asarray(rows)
    size = max(1, args.updates // args.blocks)
    print("| updates | push of the advantages PPO used | push of the meta rewards alone | std of GAE's critic share |")
    print("| --- | --- | --- | --- |")
    for lo in range(0, len(pushes), size):
        block = pushes[lo : lo + size]
        t = block[:, 0].mean() / (block[:, 0].std() + 1e-12) * np.sqrt(len(block))
        print(
            f"| {lo}-{lo + len(block)} | {block[:, 0].mean():+.3f} (t {t:+.1f}) | {block[:, 1].mean():+.3f} | {block[:, 2].mean():.0f} |"
        )
    print("final p probabilities (0 .. 1):", " ".join(f"{p:.2f}" for p in record["probs"][-1]))


if __name__ == "__main__":
    main()
