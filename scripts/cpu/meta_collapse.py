"""Why the maze planner's meta-head collapses onto one replan probability: two probes of its PPO.

    python scripts/cpu/meta_collapse.py bandit --checkpoint RUN/checkpoint.pt [--updates 40] [--seeds 2] \\
        [--effects 0 1] [--obs-scales 1 10] [--return-norm off on] [--out results/cpu/meta_collapse/bandit_NAME.md]
    python scripts/cpu/meta_collapse.py windows --checkpoint RUN/checkpoint.pt [--out results/cpu/meta_collapse/windows_NAME.md]

Both use the meta-head code as the planner runs it (``planner.meta``: networks, buffer, meta rewards,
``train_meta_head``) with the settings of ``configs.yaml``'s ``maze maze_cpu``, and a plan run's
checkpoint (its stored meta-transitions: PPO observations, prior entropies, rewards, done flags).

``bandit``: a fresh meta-head trained as the planner trains it (one PPO update every
``plan_train_every`` steps on ``MetaBuffer.update_window``'s window) on a stream made from the
stored transitions, cycled in time order, an episode ending every ``time_limit`` policy steps (the
stored done flags are not used; the stored observations keep their own step fraction). Only the
action's effect is synthetic: a step's entropy gets ``effect * p^2`` nats (p^2 the chosen replan
probability; the planner picks the candidate of highest entropy, so effect > 0 is a world where
replanning pays, effect 0 one where the choice changes nothing). ``--obs-scales`` multiplies the
observations (the input scale Adam's steps act on); ``--return-norm on`` gives the fresh head the
critic on standardised returns (``meta_return_norm``, the campaign's ``plan_norm``). Each row runs with the paper's PPO settings (lr,
num_epochs of the config) and gentler ones (lr / 10, 10 epochs): the policy's entropy on the
windows after 1, 10, 30 and the last update, the approx KL of the first, and the value it ends on.

``windows``: the checkpoint's own meta-head and optimiser state, trained from that same state on each
stored block of ``plan_update_size`` ready transitions in turn (a fresh copy per block; the last block
runs to the newest ready one, as an update's window reaches back), and on the window the run's next
update would take (``update_window`` from the checkpoint's ``trained_until``), with both settings:
per window, whether it holds an episode end, the value targets' std, the approx KL, the policy
entropy before and after. Which windows move the policy most. The blocks are not exactly the run's
past windows (those were cut where each update happened to run); they cover the same transitions.

Pure CPU: a few minutes on one loaded core.
"""

from __future__ import annotations

import argparse
import itertools
import pathlib
import sys

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(ROOT / "scripts" / "studies"))
import meta_bandit  # noqa: E402
import tools  # noqa: E402
from planner import meta, resolve_config  # noqa: E402


def policy_entropy(head: meta.MetaHead, obs: torch.Tensor) -> float:
    """Mean entropy (nats) of the meta policy over ``obs [B, D]``."""
    with torch.no_grad():
        return float(head.actor(obs).entropy().mean())


def settings(cfg: dict) -> list[tuple[str, float, int]]:
    return [("paper", cfg["lr"], cfg["num_epochs"]), ("gentle", cfg["lr"] / 10, 10)]


def bandit_run(
    stream: dict,
    cfg: dict,
    lr: float,
    epochs: int,
    effect: float,
    updates: int,
    time_limit: int,
    seed: int,
    return_norm: bool = False,
) -> dict:
    """A fresh meta-head trained on ``updates`` PPO updates of the stream -> its per-update record
    (``entropy``, ``approx_kl`` (ppo_update's mean), ``probs``, and ``step``: the stream step at which
    each update ran): ``scripts/studies/meta_bandit.py``'s ``run`` at this lr, epoch count and critic."""
    record = meta_bandit.run(
        stream,
        dict(cfg, lr=lr, num_epochs=epochs, meta_return_norm=return_norm),
        effect,
        updates,
        seed,
        time_limit=time_limit,
    )
    return {
        "entropy": record["entropy"],
        "approx_kl": record["approx_kl_update"],
        "probs": record["probs"],
        "step": record["step"],
    }


def bandit(args, state: dict, cfg: dict, config) -> list[str]:
    stored = state["buffer"]
    obs = stored["obs"].float()
    values = meta.meta_values(cfg["meta_action_quant"]).tolist()
    lines = [
        f"Stream: the {len(obs)} stored transitions of `{args.checkpoint}` (obs dim {obs.shape[1]}, norm "
        f"{float(obs.norm(dim=1).mean()):.1f}; prior entropy {np.mean(stored['entropy']):.2f} +- "
        f"{np.std(stored['entropy']):.2f} nats a step), cycled; window {cfg['plan_update_size']}, an update "
        f"every {cfg['plan_train_every']} steps, L = {cfg['seq_length']}, entropy bonus {cfg['entropy_eps']}.",
        "",
        "| effect (nats x p^2) | obs scale | critic | PPO | seed | entropy after 1 / 10 / 30 / last update "
        "| approx KL, update 1 | ends on p (its probability) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    time_limit = int(config.time_limit) // int(config.action_repeat)
    entropy, reward = np.asarray(stored["entropy"]), np.asarray(stored["reward"])
    streams = {scale: {"obs": obs * scale, "entropy": entropy, "reward": reward} for scale in args.obs_scales}
    rows = itertools.product(args.effects, args.obs_scales, args.return_norm, settings(cfg), range(args.seeds))
    for effect, scale, norm, (name, lr, epochs), seed in rows:
        rec = bandit_run(
            streams[scale], cfg, lr, epochs, effect, args.updates, time_limit, seed, return_norm=norm == "on"
        )
        ent = rec["entropy"]
        at = [ent[min(i, len(ent)) - 1] for i in (1, 10, 30, len(ent))]
        final = rec["probs"][-1]
        critic = "standardised returns" if norm == "on" else "raw returns"
        line = (
            f"| {effect:g} | {scale:g} | {critic} | {name} (lr {lr:g}, {epochs} epochs) | {seed} | "
            f"{' / '.join(f'{e:.2f}' for e in at)} | {rec['approx_kl'][0]:.3f} | "
            f"{values[int(final.argmax())]:.2f} ({final.max():.2f}) |"
        )
        print(line, flush=True)
        lines.append(line)
    lines.append(f"\nMaximum entropy over {len(values)} values: {np.log(len(values)):.2f} nats.")
    return lines


def windows(args, state: dict, cfg: dict) -> list[str]:
    stored = state["buffer"]
    dim = stored["obs"].shape[1]
    buffer = meta.MetaBuffer(cfg["buffer_size"], dim, cfg["seq_length"], cfg["rew_multiplier"], cfg["ent_multiplier"])
    buffer.load_state_dict(stored)
    size = cfg["plan_update_size"]
    ends = [g for g in range(buffer.oldest, buffer.total) if buffer.done[g % buffer.capacity]]
    head = meta.MetaHead(dim, cfg["meta_action_quant"], cfg["num_cells"], cfg["lr"])
    head.load_state_dict(state["meta_head"])
    with torch.no_grad():
        logits = head.actor.logits(buffer.obs[torch.as_tensor(buffer.rows(buffer.oldest, buffer.total))])
    top2 = logits.topk(2, -1).values
    gap = (top2[:, 0] - top2[:, 1]).numpy()
    probs = logits.softmax(-1).mean(0).tolist()
    argmax = np.bincount(logits.argmax(-1).numpy(), minlength=cfg["meta_action_quant"]).tolist()
    lines = [
        f"Its policy on the stored transitions: mean probability per value {[round(q, 3) for q in probs]}, "
        f"most probable value counts {argmax}, gap from the top logit to the second {gap.min():.1f} / "
        f"{np.median(gap):.1f} / {gap.max():.1f} nats (min / median / max).",
        f"The meta-head of `{args.checkpoint}` ({state['counters']['updates']} PPO updates) from its own state, "
        f"on each stored window of {size} transitions (global indices; episode ends at {ends}).",
        "",
        "| PPO | window | holds an episode end | value target std | approx KL | entropy before -> after |",
        "|---|---|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    starts = list(range(buffer.oldest, buffer.ready_until - size + 1, size))
    blocks = [(a, b) for a, b in zip(starts, starts[1:] + [buffer.ready_until])]
    trained_until = state["counters"].get("trained_until")
    upcoming = buffer.update_window(size, trained_until)
    if upcoming[1] > upcoming[0] and upcoming not in blocks:
        blocks.append(upcoming)
    for name, lr, epochs in settings(cfg):
        for start, stop in blocks:
            torch.manual_seed(start)
            head = meta.MetaHead(dim, cfg["meta_action_quant"], cfg["num_cells"], lr)
            head.load_state_dict(state["meta_head"])
            head.load_optimizer_state(state["meta_optimizers"])
            for opt in (head.actor_opt, head.critic_opt):
                for group in opt.param_groups:
                    group["lr"] = lr
            window = (start, stop)
            obs = buffer.obs[torch.as_tensor(buffer.rows(*window))]
            before = policy_entropy(head, obs)
            metrics = meta.train_meta_head(
                head,
                buffer,
                window,
                cfg["gamma"],
                cfg["lmbda"],
                epochs,
                cfg["sub_batch_size"],
                cfg["clip_epsilon"],
                cfg["entropy_eps"],
            )
            end = any(start <= g < stop for g in ends)
            label = f"{start}-{stop - 1}" + (" (the next update's)" if (start, stop) == upcoming else "")
            line = (
                f"| {name} (lr {lr:g}, {epochs} epochs) | {label} | {'yes' if end else ''} | "
                f"{metrics['value_target_std']:.0f} | {metrics['approx_kl']:.3f} | "
                f"{before:.2f} -> {policy_entropy(head, obs):.2f} |"
            )
            print(line, flush=True)
            lines.append(line)
    return lines


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("mode", choices=("bandit", "windows"))
    parser.add_argument("--checkpoint", type=pathlib.Path, required=True, help="a plan run's checkpoint.pt")
    parser.add_argument("--updates", type=int, default=40, help="bandit: PPO updates per row")
    parser.add_argument("--seeds", type=int, default=2, help="bandit: seeds per row")
    parser.add_argument(
        "--effects",
        type=float,
        nargs="+",
        default=[0.0, 1.0],
        help="bandit: nats added to a step's entropy times its replan probability p^2",
    )
    parser.add_argument("--obs-scales", type=float, nargs="+", default=[1.0], help="bandit: observation multipliers")
    parser.add_argument(
        "--return-norm",
        nargs="+",
        choices=("off", "on"),
        default=["off"],
        help="bandit: the critic on raw returns (the paper's), on standardised ones, or both",
    )
    parser.add_argument("--out", type=pathlib.Path, default=None, help="also write the table here (markdown)")
    args = parser.parse_args(argv)
    if not args.checkpoint.is_file():
        sys.exit(f"error: no checkpoint {args.checkpoint} (a plan run's logdir holds checkpoint.pt)")
    state = torch.load(args.checkpoint, map_location="cpu", weights_only=False).get("planner", {})
    if "buffer" not in state:
        sys.exit(f"error: {args.checkpoint} holds no meta-head buffer (a no_plan or plan_mpc run?)")
    config = tools.load_config(["maze", "maze_cpu", "meta_paper"], [])  # the listing it studies
    cfg = resolve_config(config)
    lines = bandit(args, state, cfg, config) if args.mode == "bandit" else windows(args, state, cfg)
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    torch.set_num_threads(1)  # set here, not in main(): a test calling main() keeps its process's settings
    torch.set_flush_denormal(True)
    main()
