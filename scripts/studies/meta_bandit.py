"""Known-answer bandits for the meta-head: does its PPO learn when to replan where the answer is known?

    python scripts/studies/meta_bandit.py [--checkpoint RUN/checkpoint.pt] [--updates 300] [--seeds 3] \\
        [--scales 1 10] [--settings paper default] [--worlds replan commit neutral] \\
        [--out results/cpu/meta_head]

A fresh meta-head is trained exactly as the planner trains it (``planner.meta``: network, buffer,
meta rewards, ``update_window``, ``train_meta_head``; one PPO update every ``plan_train_every``
steps once ``buffer_minimum`` meta rewards are ready) on a stream of meta-transitions, cycled in
time order with an episode end every ``time_limit`` steps. The stream is a plan run's stored
transitions (``--checkpoint``: real PPO observations, prior entropies, rewards) or, without one, a
synthetic stream of the same shape (:func:`synthetic_stream`). Only the effect of the choice is
synthetic: the step's prior entropy gets ``sign * effect * p^2`` nats, p^2 the chosen replan
probability. Three worlds:

* ``replan``  (sign +1): replanning pays; the answer is p = 1.
* ``commit``  (sign -1): replanning costs; the answer is p = 0.
* ``neutral`` (no effect): the choice changes nothing; the answer is "stay undecided" (entropy).

``--effect`` defaults to the stream's per-step prior-entropy std (the effect is then as large as
what the world already varies by). ``--scales`` multiplies the observations (the input scale the
optimiser's first steps act on). ``--settings``: ``paper`` is the paper's listing alone (block
``meta_paper``), ``default`` the config as configs.yaml gives it; both on ``maze maze_cpu``'s
planner keys.

Writes ``bandit.md`` (the table), ``bandit.csv`` (entropy and p-probabilities after every update,
per row) and ``entropy.png`` (entropy over updates per world, setting and scale) under ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import pathlib
import sys
import time

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import tools  # noqa: E402
from planner import meta, ppo, resolve_config  # noqa: E402

WORLDS = {"replan": 1.0, "commit": -1.0, "neutral": 0.0}
ANSWER = {"replan": -1, "commit": 0}  # index of the p value that must end most probable


def planner_config(
    setting: str, suite: tuple[str, ...] = ("maze", "maze_cpu"), overrides: tuple[str, ...] = ()
) -> dict:
    """The planner keys of ``suite`` (``default``) or of ``suite`` + ``meta_paper`` (``paper``),
    then ``overrides`` (``--key value`` pairs, as on dreamer.py's command line)."""
    names = list(suite) + (["meta_paper"] if setting == "paper" else [])
    if setting not in ("paper", "default"):
        raise ValueError(f"setting must be paper or default, got {setting!r}")
    return resolve_config(tools.load_config(names, list(overrides)))


def synthetic_stream(steps: int = 1024, dim: int = 3334, seed: int = 0, time_limit: int = 300, rank: int = 32) -> dict:
    """A stream shaped like a maze_cpu run's meta-transitions (``results/cpu/meta_collapse/``: 3,334
    features, ~70% nonzero, norm ~18-28; prior entropy ~20 nats a step varying slowly; reward -1 a
    step). The features are correlated as a world model's are: ``rank`` latent AR(1) factors
    (reset at each episode start) read through random loadings, each feature with its own scale
    (log-uniform over two decades) and offset, plus 10% independent noise; 30% of the features
    are always 0. Column 0 is the step fraction (step in episode / time limit), as in the real
    observation. Nothing in the stream tells of the effect of the choice: the head must learn it.

    Returns ``obs [steps, dim]`` (float32 tensor), ``entropy [steps]``, ``reward [steps]`` (numpy)."""
    rng = np.random.default_rng(seed)
    scale = np.exp(rng.uniform(np.log(0.01), np.log(1.0), dim)).astype(np.float32)
    offset = rng.normal(0, 1, dim).astype(np.float32) * scale
    active = rng.random(dim) < 0.7
    loadings = (rng.normal(0, 1, (rank, dim)) / np.sqrt(rank)).astype(np.float32)
    factors = np.zeros((steps, rank), np.float32)
    for t in range(steps):
        fresh = rng.normal(0, 1, rank)
        factors[t] = fresh if t % time_limit == 0 else 0.95 * factors[t - 1] + np.sqrt(1 - 0.95**2) * fresh
    signal = factors @ loadings + 0.1 * rng.normal(0, 1, (steps, dim)).astype(np.float32)
    obs = np.where(active, offset + scale * signal, 0.0).astype(np.float32)
    obs[:, 0] = (np.arange(steps) % time_limit) / time_limit
    drift = np.zeros(steps)
    for t in range(1, steps):
        drift[t] = 0.95 * drift[t - 1] + rng.normal(0, 1)
    entropy = 20.0 + 2.0 * drift / drift.std()
    reward = np.full(steps, -1.0)
    reward[rng.random(steps) < 0.05] += 0.25  # the maze's rare new-ground bonus
    return {"obs": torch.as_tensor(obs), "entropy": entropy.astype(np.float32), "reward": reward.astype(np.float32)}


def checkpoint_stream(path: pathlib.Path) -> dict:
    """The stored meta-transitions of a plan run's checkpoint (its planner state's buffer)."""
    state = torch.load(path, map_location="cpu", weights_only=False)
    planner = state.get("planner") or state.get("agent", {}).get("planner")
    if planner is None or "buffer" not in planner:
        raise SystemExit(f"{path} holds no planner buffer (a plan run's checkpoint.pt has one)")
    stored = planner["buffer"]
    return {
        "obs": stored["obs"].float(),
        "entropy": np.asarray(stored["entropy"], np.float32),
        "reward": np.asarray(stored["reward"], np.float32),
    }


def run(
    stream: dict, cfg: dict, effect: float, updates: int, seed: int, time_limit: int = 300, obs_scale: float = 1.0
) -> dict:
    """A fresh meta-head trained on ``updates`` PPO updates of the stream with ``effect * p^2``
    nats added to each step's entropy -> per-update lists: ``entropy`` (mean policy entropy over
    the window after the update), ``probs [Q]`` (mean over the window), ``approx_kl``
    (``approx_kl_final``: stored vs new log-prob), ``approx_kl_update`` (``ppo_update``'s mean over
    its steps), ``explained_variance`` (before the update) and ``step`` (the stream step of each)."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    obs_all = stream["obs"] * obs_scale
    entropy_all, reward_all = stream["entropy"], stream["reward"]
    quant = cfg["meta_action_quant"]
    head = meta.MetaHead(
        obs_all.shape[1],
        quant,
        cfg["num_cells"],
        cfg["lr"],
        return_norm=cfg["meta_return_norm"],
        obs_norm=cfg["meta_obs_norm"],
    )
    buffer = meta.MetaBuffer(
        cfg["buffer_size"], obs_all.shape[1], cfg["seq_length"], cfg["rew_multiplier"], cfg["ent_multiplier"]
    )
    record = {"entropy": [], "approx_kl": [], "approx_kl_update": [], "probs": [], "explained_variance": [], "step": []}
    trained_until, last_train, step = None, None, 0
    offset = int(rng.integers(len(obs_all)))
    while len(record["entropy"]) < updates:
        row = (offset + step) % len(obs_all)
        obs = obs_all[row : row + 1]
        with torch.no_grad():
            policy = head.policy(obs)
            action = int(policy.sample())
            log_prob = float(policy.log_prob(torch.tensor(action)))
        entropy = float(entropy_all[row]) + effect * float(meta.replan_probability(action, quant))
        buffer.add(
            obs,
            action,
            log_prob,
            implemented=False,
            forced=False,
            entropy=entropy,
            reward=float(reward_all[row]),
            done=(step + 1) % time_limit == 0,
        )
        step += 1
        if last_train is not None and step - last_train < cfg["plan_train_every"]:
            continue
        if buffer.num_ready < max(1, cfg["buffer_minimum"]):
            continue
        window = buffer.update_window(cfg["plan_update_size"], trained_until)
        metrics = meta.train_meta_head(
            head,
            buffer,
            window,
            cfg["gamma"],
            cfg["lmbda"],
            cfg["num_epochs"],
            cfg["sub_batch_size"],
            cfg["clip_epsilon"],
            cfg["entropy_eps"],
            target_kl=cfg["meta_target_kl"] or None,
            max_grad_norm=cfg["meta_max_grad_norm"] or None,
            advantage=cfg["meta_advantage"],
            kl_overshoot=cfg["meta_kl_overshoot"],
            kl_states=cfg["meta_kl_states"],
        )
        last_train, trained_until = step, window[1]
        with torch.no_grad():
            policy = head.policy(buffer.obs[torch.as_tensor(buffer.rows(*window))])
        record["entropy"].append(float(policy.entropy().mean()))
        record["probs"].append(policy.probs.mean(0).numpy())
        record["approx_kl"].append(metrics["approx_kl_final"])
        record["explained_variance"].append(metrics["explained_variance"])
        record["approx_kl_update"].append(metrics["approx_kl"])  # ppo_update's mean over its steps
        record["step"].append(step)
    return record


def credit_signal(
    stream: dict,
    effect: float,
    window: int,
    seq_length: int = 8,
    gamma: float = 0.99,
    lmbda: float = 0.95,
    steps: int = 20000,
    seed: int = 0,
    center: bool = True,
) -> tuple[float, float]:
    """Where PPO's credit for the choice points, without any network: uniform random choices over
    the stream (cycled to ``steps``), ``effect * p^2`` added to each step's entropy, the meta rewards
    and GAE (value 0) as the planner computes them, advantages standardised per consecutive window
    of ``window`` transitions as ``ppo_update`` does (``center=False``: divided by their std only).
    -> ``(mean over windows of mean(A_norm * (p^2 - E p^2)), its t statistic)``: the policy
    gradient's push toward larger p (positive: toward what pays when ``effect`` > 0)."""
    rng = np.random.default_rng(seed)
    rows = np.arange(steps) % len(stream["entropy"])
    quant_values = np.linspace(0.0, 1.0, 5) ** 2
    p2 = quant_values[rng.integers(0, 5, steps)]
    entropy = np.asarray(stream["entropy"], np.float64)[rows] + effect * p2
    done = (np.arange(steps) + 1) % 300 == 0
    rewards, ready = meta.meta_rewards(np.asarray(stream["reward"])[rows], entropy, done, seq_length)
    n = int(ready.sum())
    zeros = torch.zeros(n, dtype=torch.float64)
    advantage, _ = ppo.gae(
        torch.as_tensor(rewards[:n]), zeros, zeros, torch.as_tensor(done[:n], dtype=torch.float64), gamma, lmbda
    )
    advantage = advantage.numpy()
    pushes = []
    for start in range(0, n - window + 1, window):
        a = advantage[start : start + window]
        a = (a - a.mean() if center else a) / (a.std() + 1e-8)
        pushes.append(float(np.mean(a * (p2[start : start + window] - quant_values.mean()))))
    pushes = np.asarray(pushes)
    return float(pushes.mean()), float(pushes.mean() / (pushes.std() + 1e-12) * np.sqrt(len(pushes)))


def verdict(world: str, record: dict, min_prob: float = 0.6, min_entropy: float = 1.0) -> bool:
    """The known answer: ``replan``/``commit`` end with p = 1 / p = 0 most probable at >= ``min_prob``;
    ``neutral`` keeps the entropy >= ``min_entropy`` nats after every update."""
    if world == "neutral":
        return min(record["entropy"]) >= min_entropy
    final = record["probs"][-1]
    answer = ANSWER[world] % len(final)
    return int(np.argmax(final)) == answer and float(final[answer]) >= min_prob


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--checkpoint", type=pathlib.Path, help="a plan run's checkpoint.pt (default: synthetic stream)"
    )
    parser.add_argument("--updates", type=int, default=300)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + seeds - 1")
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0, 10.0])
    parser.add_argument("--settings", nargs="+", choices=("paper", "default"), default=["paper", "default"])
    parser.add_argument("--worlds", nargs="+", choices=tuple(WORLDS), default=list(WORLDS))
    parser.add_argument("--effect", type=float, default=None, help="nats x p^2 (default: the stream's entropy std)")
    parser.add_argument("--out", type=pathlib.Path, default=None)
    parser.add_argument(
        "--credit",
        action="store_true",
        help="only the credit table (credit_signal): the sign of PPO's push by window and effect",
    )
    parser.add_argument(
        "--set",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="config overrides for both settings, e.g. --set lr=3e-4 meta_target_kl=0.01",
    )
    args = parser.parse_args(argv)
    torch.set_flush_denormal(True)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    stream = checkpoint_stream(args.checkpoint) if args.checkpoint else synthetic_stream()
    source = f"`{args.checkpoint}`" if args.checkpoint else "the synthetic stream (`synthetic_stream()`)"
    effect = args.effect if args.effect is not None else float(np.std(stream["entropy"]))
    obs = stream["obs"]
    if args.credit:
        lines = [
            f"Credit for the choice without a network: uniform random choices on {source}, effect x p^2 nats, "
            f"meta rewards (L = 8) and GAE (0.99, 0.95, value 0), advantages standardised per window of "
            f"consecutive transitions; the push toward larger p, mean(A_norm (p^2 - E p^2)) over 20,000 steps, "
            f"with its t statistic (positive: toward what pays).",
            "",
            "| effect (nats x p^2) | window | GAE lambda 0.95 (the listing), centred as ppo_update | lambda 0.95, "
            "scaled only | lambda 0.5, centred | lambda 0, centred |",
            "|---|---|---|---|---|---|",
        ]
        scale = float(np.std(stream["entropy"]))
        for eff in (1.0, 10.0, 40.0):
            for window in (32, 256):
                cells = [
                    credit_signal(stream, eff * scale, window, lmbda=lm, center=c)
                    for lm, c in ((0.95, True), (0.95, False), (0.5, True), (0.0, True))
                ]
                lines.append(
                    f"| {eff * scale:.3g} ({eff:g} x the stream's std) | {window} | "
                    + " | ".join(f"{v:+.4f} (t {t:+.1f})" for v, t in cells)
                    + " |"
                )
        print("\n".join(lines))
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "credit.md").write_text("\n".join(lines) + "\n")
        return
    header = [
        f"Stream: {len(obs)} transitions of {source} (obs dim {obs.shape[1]}, mean norm "
        f"{float(obs.norm(dim=1).mean()):.1f}; prior entropy {np.mean(stream['entropy']):.2f} +- "
        f"{np.std(stream['entropy']):.2f} nats a step), cycled; effect {effect:.2f} nats x p^2; "
        f"{args.updates} updates, seeds {seeds[0]}-{seeds[-1]}.",
        "",
        "| world | obs scale | PPO | seed | entropy after 1 / 10 / 100 / last (min) | largest approx KL "
        "| explained variance, last half | final p probabilities (0 .. 1) | known answer |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    print("\n".join(header), flush=True)
    lines, curves, passed = list(header), [], {}
    for world, scale, setting, seed in itertools.product(args.worlds, args.scales, args.settings, seeds):
        cfg = planner_config(
            setting, overrides=tuple(x for kv in args.set for x in (f"--{kv.split('=')[0]}", kv.split("=", 1)[1]))
        )
        started = time.perf_counter()
        rec = run(stream, cfg, WORLDS[world] * effect, args.updates, seed, obs_scale=scale)
        ent = rec["entropy"]
        at = [ent[min(i, len(ent)) - 1] for i in (1, 10, 100, len(ent))]
        ev = [v for v in rec["explained_variance"][len(ent) // 2 :] if not math.isnan(v)]
        ok = verdict(world, rec)
        passed.setdefault((world, scale, setting), []).append(ok)
        line = (
            f"| {world} | {scale:g} | {setting} | {seed} | {' / '.join(f'{e:.2f}' for e in at)} ({min(ent):.2f}) | "
            f"{max(rec['approx_kl']):.3g} | {np.mean(ev) if ev else math.nan:.2f} | "
            f"{' '.join(f'{p:.2f}' for p in rec['probs'][-1])} | {'met' if ok else 'missed'} |"
        )
        print(line, f"({time.perf_counter() - started:.0f} s)", flush=True)
        lines.append(line)
        for i, (e, probs) in enumerate(zip(ent, rec["probs"])):
            curves.append(
                {
                    "world": world,
                    "scale": scale,
                    "setting": setting,
                    "seed": seed,
                    "update": i + 1,
                    "entropy": e,
                    "approx_kl": rec["approx_kl"][i],
                    **{f"prob_{j}": p for j, p in enumerate(probs)},
                }
            )
    lines += ["", "| world | obs scale | PPO | seeds meeting the known answer |", "|---|---|---|---|"]
    lines += [f"| {w} | {s:g} | {st} | {sum(v)} of {len(v)} |" for (w, s, st), v in passed.items()]
    print("\n".join(lines[-len(passed) - 2 :]), flush=True)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "bandit.md").write_text("\n".join(lines) + "\n")
        with open(args.out / "bandit.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(curves[0]))
            writer.writeheader()
            writer.writerows(curves)
        plot(curves, args.out / "entropy.png")


def plot(curves: list[dict], path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    worlds = list(dict.fromkeys(c["world"] for c in curves))
    scales = list(dict.fromkeys(c["scale"] for c in curves))
    fig, axes = plt.subplots(len(scales), len(worlds), figsize=(4 * len(worlds), 3 * len(scales)), squeeze=False)
    colors = {"paper": "tab:red", "default": "tab:blue"}
    for (i, scale), (j, world) in itertools.product(enumerate(scales), enumerate(worlds)):
        ax = axes[i][j]
        keys = dict.fromkeys((c["setting"], c["seed"]) for c in curves if c["world"] == world and c["scale"] == scale)
        for setting, seed in keys:
            rows = [
                c for c in curves if (c["world"], c["scale"], c["setting"], c["seed"]) == (world, scale, setting, seed)
            ]
            ax.plot(
                [r["update"] for r in rows],
                [r["entropy"] for r in rows],
                color=colors.get(setting, "k"),
                alpha=0.7,
                label=setting if seed == 0 else None,
            )
        ax.axhline(math.log(5), color="gray", ls=":", lw=1)
        ax.set_title(f"{world}, obs x{scale:g}")
        ax.set_ylim(-0.05, 1.7)
        ax.set_xlabel("PPO update")
        ax.set_ylabel("meta policy entropy (nats)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


if __name__ == "__main__":
    main()
