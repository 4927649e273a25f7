"""Why does (or doesn't) the planner help? Diagnose finished runs from their checkpoint and replay.

    python scripts/diagnose.py runs/maze_porosity_small/maze_p0.4/*/* --out results/small/diagnosis

For each run directory (config.yaml, checkpoint.pt, train_eps/), with the final weights:

* **World model**: open-loop prediction error. ``--sequences`` windows of ``--length`` steps from
  the newest episodes; ``--context`` steps observed, the rest imagined from the recorded actions
  (:meth:`models.WorldModel.open_loop`). Per image key, the mean squared error per pixel (images
  in [0, 1]) at each imagined step, beside the error of repeating the last observed frame (a model
  that learned nothing about motion scores about that), and the reconstruction error of the
  observed steps (can the model represent the frame at all?). Also the posterior-prior KL on the
  same windows.
* **Entropy signal**: the newest ``--episodes`` episodes filtered step by step; the prior entropy
  H(p(z_t | h_t)) (what the planner scores) and the KL at steps that enter new ground versus steps
  on ground the episode has already covered. New ground is read from the maze's ``map``
  observation (visited map cells are white and stay white): a step is new when the white count
  rises above every earlier count of the episode. Needs a ``map`` key (the maze); skipped otherwise.
* **Reward resolution**: on the same episodes, the recorded reward and the reward head's prediction
  on new-ground against covered steps (box pickups left out): does the head see the exploration
  reward, or is it under a two-hot bin? Needs the ``map`` key.
* **Actor**: on the posterior states of the same episodes, the task actor's mode and sampling
  noise per action dimension: the mode's mean, how much it varies across states (near 0: the actor
  does the same thing whatever it sees), the share of states where it sits at the bound of [-1, 1]
  (a saturated tanh passes almost no gradient, so such a mean rarely comes back), and the mean std.
  A discrete actor: the share of states whose mode is the most common action, and the mean entropy.
* **Candidates**: from ``--states`` posterior states of those episodes, the planner's own
  :class:`planner.candidates.CandidateRollout` (the run's N, H and score weights, the task actor,
  prior entropy): the spread of the candidates' scores, entropies and rewards, how far the best
  candidate's score lies above the mean in units of the spread, and ``chosen_mode_rank`` (0: the
  chosen first action is the one nearest the actor's mode; ~0.5: unrelated). Per action dimension,
  what the candidates do and what the choice changes (:func:`action_preference`): the candidates'
  mean action, the chosen plan's mean action minus theirs, and the correlation across candidates
  between a plan's mean action and its score (which way the score pulls). For a run without the
  planner this asks what the planner *would* choose with that run's model and actor.
* **Training curves**: the first and last values (mean of ``--curve-points`` logs) of the world
  model's, the meta-head's and the planner's metrics in metrics.jsonl.

Writes ``<out>/diagnosis.json`` (everything, per run, with the per-step prior entropies the box
plot draws, rounded to 1e-4 nats), ``<out>/diagnosis.csv`` (one row per run, the headline numbers)
and ``<out>/open_loop_error.png``, ``<out>/entropy_new_vs_seen.png``.

``--merge``: keep the runs already in ``<out>/diagnosis.json`` that are not diagnosed again, and
write the table and the figures over the union. A diagnosis needs the run's checkpoint and replay,
which stay out of git, so a run collected on another machine can only be kept, not redone (an
entry saved without its per-step entropies is drawn as its mean +- SEM).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import pathlib
import sys

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import distributions  # noqa: E402
import dreamer  # noqa: E402
import replay as replay_lib  # noqa: E402
import tools  # noqa: E402
from planner import candidates  # noqa: E402

CURVE_KEYS = (
    "kl",
    "prior_entropy",
    "posterior_entropy",
    "image_loss",
    "map_loss",
    "reward_loss",
    "episode_length",
    "boxes_found",
    "visited_fraction",
    "map_coverage",
    "meta_value_loss",
    "meta_explained_variance",
    "meta_entropy",
    "plan_replan_rate",
    "plan_length_mean",
    "plan_candidate_score_std",
    "plan_candidate_entropy_std",
    "plan_chosen_mode_rank",
    "plan_candidate_mode_distance",
    "plan_latency_median",
)


def new_ground(map_frames: np.ndarray) -> np.ndarray:
    """``map [T, H, W, 3] uint8`` -> ``bool [T]``: the step's white (visited) count exceeds every
    earlier step's (step 0 is not new: it is where the episode starts)."""
    white = (map_frames == 255).all(-1).reshape(len(map_frames), -1).sum(-1)
    best_before = np.maximum.accumulate(np.concatenate([[white[0]], white[:-1]]))
    new = white > best_before
    new[0] = False
    return new


@torch.no_grad()
def open_loop_error(agent, batch: dict[str, np.ndarray], context: int) -> dict[str, dict[str, list[float]]]:
    """Per image key: MSE per pixel at each imagined step (model, and repeat-last-frame baseline)."""
    wm = agent.world_model
    data = wm.preprocess(agent.to_tensors(batch))
    predicted = wm.open_loop(data, context)
    out = {}
    for key, pred in predicted.items():
        if key not in data or data[key].dim() != 5:  # image keys only: [B, T, H, W, C]
            continue
        truth = data[key]
        model = ((pred[:, context:] - truth[:, context:]) ** 2).mean((0, 2, 3, 4))
        repeat = ((truth[:, context - 1 : context] - truth[:, context:]) ** 2).mean((0, 2, 3, 4))
        reconstruction = ((pred[:, :context] - truth[:, :context]) ** 2).mean()  # observed steps
        out[key] = {"model": model.tolist(), "repeat_last": repeat.tolist(), "reconstruction": float(reconstruction)}
    embed = wm.encoder(data)
    post, prior = wm.rssm.observe(embed, data["action"], data["is_first"])
    kl, _ = wm.rssm.kl_terms(post, prior)
    out["kl"] = float(kl.mean())
    return out


@torch.no_grad()
def filter_episodes(agent, episodes) -> list[dict]:
    """Each episode filtered through the world model once (every signal below reads this pass):
    ``{"episode", "post", "prior", "new", "seen"}``, posteriors and priors ``[1, T, ...]``, with the
    new-ground and covered-ground step masks from the maze's ``map`` key (None without one). Step 0
    is neither: it is where the episode starts."""
    wm = agent.world_model
    out = []
    for episode in episodes:
        data = wm.preprocess(agent.to_tensors(replay_lib.episode_batch(episode)))
        post, prior = wm.rssm.observe(wm.encoder(data), data["action"], data["is_first"])
        new = seen = None
        if "map" in episode:
            new = new_ground(episode["map"])  # step 0 is never new
            seen = ~new
            seen[0] = False
        out.append({"episode": episode, "post": post, "prior": prior, "new": new, "seen": seen})
    return out


@torch.no_grad()
def entropy_signal(agent, filtered: list[dict]) -> dict[str, float] | None:
    """Prior entropy and KL at steps on new versus covered ground (``filter_episodes``'s episodes;
    None without a ``map`` key)."""
    if filtered[0]["new"] is None:
        return None
    rssm = agent.world_model.rssm
    ent_new, ent_seen, kl_new, kl_seen = [], [], [], []
    for f in filtered:
        entropy = rssm.get_dist(f["prior"]).entropy()[0].numpy()
        kl = rssm.kl_terms(f["post"], f["prior"])[0][0].numpy()
        ent_new.append(entropy[f["new"]]), ent_seen.append(entropy[f["seen"]])
        kl_new.append(kl[f["new"]]), kl_seen.append(kl[f["seen"]])
    cat = lambda parts: np.concatenate(parts) if parts else np.zeros(0)
    ent_new, ent_seen, kl_new, kl_seen = map(cat, (ent_new, ent_seen, kl_new, kl_seen))
    sem = lambda x: float(x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else float("nan")
    mean = lambda x: float(x.mean()) if len(x) else float("nan")
    return {
        "steps_new": int(len(ent_new)),
        "steps_seen": int(len(ent_seen)),
        "prior_entropy_new": mean(ent_new),
        "prior_entropy_new_sem": sem(ent_new),
        "prior_entropy_seen": mean(ent_seen),
        "prior_entropy_seen_sem": sem(ent_seen),
        "kl_new": mean(kl_new),
        "kl_new_sem": sem(kl_new),
        "kl_seen": mean(kl_seen),
        "kl_seen_sem": sem(kl_seen),
        "_entropy_new": ent_new.tolist(),
        "_entropy_seen": ent_seen.tolist(),
    }


@torch.no_grad()
def reward_signal(agent, filtered: list[dict]) -> dict[str, float] | None:
    """Does the reward head resolve the exploration reward? On steps that enter new ground against
    steps on covered ground (``filter_episodes``'s episodes): the recorded reward, the reward head's
    prediction (mode, from the posterior feature of the same step) and its absolute error.
    ``predicted_gap`` near ``reward_gap`` means the head tells the two apart; near 0 means the
    exploration reward is lost under its resolution. Steps that find a box are left out of both
    (their +50 would swamp the means). None without a ``map`` key."""
    if filtered[0]["new"] is None:
        return None
    wm = agent.world_model
    true_new, true_seen, pred_new, pred_seen = [], [], [], []
    for f in filtered:
        predicted = wm.heads["reward"](wm.rssm.get_feat(f["post"])).mode()[0, :, 0].numpy()
        reward = np.asarray(f["episode"]["reward"], dtype=np.float64)
        ordinary = np.abs(reward - np.median(reward)) < 20.0  # no box pickup on this step
        new, seen = f["new"] & ordinary, f["seen"] & ordinary
        true_new.append(reward[new]), true_seen.append(reward[seen])
        pred_new.append(predicted[new]), pred_seen.append(predicted[seen])
    true_new, true_seen, pred_new, pred_seen = (np.concatenate(p) for p in (true_new, true_seen, pred_new, pred_seen))
    mean = lambda x: float(x.mean()) if len(x) else float("nan")
    return {
        "steps_new": int(len(true_new)),
        "steps_seen": int(len(true_seen)),
        "reward_new": mean(true_new),
        "reward_seen": mean(true_seen),
        "predicted_new": mean(pred_new),
        "predicted_seen": mean(pred_seen),
        "abs_error_new": mean(np.abs(pred_new - true_new)),
        "abs_error_seen": mean(np.abs(pred_seen - true_seen)),
        "reward_gap": mean(true_new) - mean(true_seen),
        "predicted_gap": mean(pred_new) - mean(pred_seen),
    }


@torch.no_grad()
def actor_signal(agent, filtered: list[dict], saturated: float = 0.95) -> dict[str, float]:
    """What the task actor does on the posterior states of ``filter_episodes``'s episodes.

    A continuous actor, per action dimension ``i``: ``mode_mean_i`` and ``mode_spread_i`` (the mean
    and the across-state std of its mode: ~0 spread is an actor that ignores what it sees),
    ``saturated_i`` (share of states with |mode| > ``saturated``) and ``std_i`` (mean sampling std).
    A discrete actor: ``majority_share`` (share of states whose mode is the most common action; 1.0
    is a constant policy) and ``entropy``."""
    rssm, actor = agent.world_model.rssm, agent.behavior.actor
    policy = actor(torch.cat([rssm.get_feat(f["post"])[0] for f in filtered], 0))  # [N, A]
    if isinstance(policy, distributions.GaussianLatent):
        mode, std = policy.mode().numpy(), policy.std.numpy()
        out = {}
        for i in range(mode.shape[1]):
            out.update(
                {
                    f"mode_mean_{i}": float(mode[:, i].mean()),
                    f"mode_spread_{i}": float(mode[:, i].std()),
                    f"saturated_{i}": float((np.abs(mode[:, i]) > saturated).mean()),
                    f"std_{i}": float(std[:, i].mean()),
                }
            )
        return out
    choice = policy.mode().argmax(-1).numpy()
    return {"majority_share": float(np.bincount(choice).max() / len(choice)), "entropy": float(policy.entropy().mean())}


def action_preference(actions: torch.Tensor, scores: torch.Tensor, best: int) -> dict[str, float]:
    """Which way one planning call's choice moves the executed actions, per action dimension ``i``.

    ``actions [H, N, A]`` (the candidates' imagined actions), ``scores [N]``, ``best`` the chosen
    index. Each candidate's action is averaged over its H steps, then: ``candidate_action_i`` (the
    mean over candidates: what the actor's samples do), ``chosen_action_shift_i`` (the chosen plan's
    minus that mean: what the choice adds) and ``score_action_corr_i`` (the Pearson correlation
    across candidates between the plan's mean action and its score; 0 where either is constant)."""
    plan_mean = actions.double().mean(0)  # [N, A]
    centred, score = plan_mean - plan_mean.mean(0), scores.double() - scores.double().mean()
    norm = centred.norm(dim=0) * score.norm()
    corr = torch.where(norm > 0, (centred * score[:, None]).sum(0) / norm.clamp_min(1e-300), torch.zeros_like(norm))
    out = {}
    for i in range(plan_mean.shape[1]):
        out[f"candidate_action_{i}"] = float(plan_mean[:, i].mean())
        out[f"chosen_action_shift_{i}"] = float(centred[best, i])
        out[f"score_action_corr_{i}"] = float(corr[i])
    return out


@torch.no_grad()
def candidate_spread(agent, config, filtered: list[dict], states: int, rng: np.random.Generator) -> dict[str, float]:
    """The planner's candidate statistics from ``states`` posterior states of ``filter_episodes``'s episodes."""
    wm = agent.world_model
    rollout = candidates.CandidateRollout(
        config.plan_choices,
        config.plan_max_horizon,
        config.plan_reward_weight,
        config.plan_entropy_weight,
        cuda_graph=False,
    )
    posts = [f["post"] for f in filtered]
    summaries, margins = [], []
    for _ in range(states):
        post = posts[rng.integers(len(posts))]
        t = int(rng.integers(post["deter"].shape[1]))
        start = {k: v[:, t] for k, v in post.items()}
        result = rollout(wm.rssm, wm.heads["reward"], agent.behavior.actor, start)
        summary = result.summary_dict()
        summary.update(action_preference(result.actions, result.scores, int(result.best)))
        summaries.append(summary)
        spread = summary["candidate_score_std"]
        margins.append((summary["chosen_score"] - summary["candidate_score"]) / spread if spread > 0 else 0.0)
    out = {name: float(np.mean([s[name] for s in summaries])) for name in (summaries[0] if summaries else ())}
    out["chosen_score_margin_in_std"] = float(np.mean(margins))
    return out


def curve_ends(metrics_path: pathlib.Path, points: int) -> dict[str, dict[str, float]]:
    """``{key: {"start", "end", "start_step", "end_step"}}``: means of the first and last ``points`` logs."""
    rows = [json.loads(line) for line in open(metrics_path) if line.strip()] if metrics_path.exists() else []
    out = {}
    for key in CURVE_KEYS:
        series = [(r["step"], r[key]) for r in rows if key in r and r[key] is not None and np.isfinite(r[key])]
        if not series:
            continue
        head, tail = series[:points], series[-points:]
        out[key] = {
            "start": float(np.mean([v for _, v in head])),
            "end": float(np.mean([v for _, v in tail])),
            "start_step": head[0][0],
            "end_step": tail[-1][0],
        }
    return out


def diagnose(logdir: pathlib.Path, args) -> dict:
    config, agent, episodes = dreamer.load_run(logdir)
    rng = np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)
    newest = episodes[-args.episodes :]
    result = {
        "logdir": str(logdir),
        "use_plan": bool(config.use_plan),
        "task": config.task,
        "seed": config.seed,
        "episodes_on_disk": len(episodes),
    }
    batch = replay_lib.sample_windows(newest, args.sequences, args.length, rng)
    if batch is None:
        raise tools.ConfigError(f"no episode of {logdir} holds {args.length} steps; use a smaller --length")
    result["open_loop"] = open_loop_error(agent, batch, args.context)
    filtered = filter_episodes(agent, newest)  # one pass of the world model for every signal
    result["entropy_signal"] = entropy_signal(agent, filtered)
    result["reward_signal"] = reward_signal(agent, filtered)
    result["actor"] = actor_signal(agent, filtered)
    result["candidates"] = candidate_spread(agent, config, filtered, args.states, rng)
    result["curves"] = curve_ends(logdir / "metrics.jsonl", args.curve_points)
    return result


def run_name(logdir: pathlib.Path) -> str:
    """``.../<task>/<method>/<seed>`` -> ``task/method/seed`` (the runner's layout).

    The name comes from the path as given (made absolute against the working directory), not from
    where a symlink in it points: a campaign's ``maze_p0.4/dreamer/0`` linked to a sizing run's logdir
    is named ``maze_p0.4/dreamer/0``, not after the sizing run. (A relative path typed inside a linked
    directory still names the target: the process's working directory is the resolved one.)
    """
    return "/".join(pathlib.Path(os.path.abspath(logdir)).parts[-3:])


def flat_row(name: str, result: dict) -> dict[str, object]:
    row: dict[str, object] = {"run": name}
    for key, errors in result["open_loop"].items():
        if isinstance(errors, dict):
            row[f"open_loop_mse_{key}"] = float(np.mean(errors["model"]))
            row[f"repeat_last_mse_{key}"] = float(np.mean(errors["repeat_last"]))
            row[f"reconstruction_mse_{key}"] = errors["reconstruction"]
        else:
            row[f"open_loop_{key}"] = errors
    for key, value in (result["entropy_signal"] or {}).items():
        if not key.startswith("_"):
            row[f"signal_{key}"] = value
    row.update({f"reward_{k}": v for k, v in (result.get("reward_signal") or {}).items()})
    row.update({f"actor_{k}": v for k, v in (result.get("actor") or {}).items()})
    row.update({f"cand_{k}": v for k, v in result["candidates"].items()})
    for key, ends in result["curves"].items():
        row[f"{key}_start"], row[f"{key}_end"] = ends["start"], ends["end"]
    return row


def plot(results: dict[str, dict], out: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted({k for r in results.values() for k, v in r["open_loop"].items() if isinstance(v, dict)})
    fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 3.5), squeeze=False)
    for ax, key in zip(axes[0], keys):
        for name, r in results.items():
            errors = r["open_loop"][key]
            (line,) = ax.plot(range(1, len(errors["model"]) + 1), errors["model"], label=name, lw=1)
            ax.plot(
                range(1, len(errors["repeat_last"]) + 1), errors["repeat_last"], color=line.get_color(), ls=":", lw=1
            )
        ax.set(
            title=f"open-loop error, {key} (dotted: repeat last frame)", xlabel="imagined step", ylabel="MSE per pixel"
        )
    axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "open_loop_error.png", dpi=120)
    plt.close(fig)

    signal = {n: r["entropy_signal"] for n, r in results.items() if r["entropy_signal"]}
    if signal:
        fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(signal)), 4))
        positions = np.arange(len(signal))
        for side, offset, color in (("seen", -0.18, "white"), ("new", 0.18, "tab:orange")):
            sampled = [
                (x, s[f"_entropy_{side}"] or [np.nan])
                for x, s in zip(positions, signal.values())
                if f"_entropy_{side}" in s
            ]
            if sampled:
                parts = ax.boxplot(
                    [d for _, d in sampled],
                    positions=[x + offset for x, _ in sampled],
                    widths=0.3,
                    showfliers=False,
                    patch_artist=True,
                )
                for patch in parts["boxes"]:
                    patch.set_facecolor(color)
            # entries kept from a diagnosis.json saved without the samples: mean +- SEM
            for x, s in zip(positions, signal.values()):
                if f"_entropy_{side}" not in s:
                    ax.errorbar(
                        x + offset,
                        s[f"prior_entropy_{side}"],
                        yerr=s[f"prior_entropy_{side}_sem"],
                        fmt="s",
                        color="black",
                        mfc=color,
                        capsize=3,
                    )
        ax.set_xticks(positions, list(signal), rotation=45, ha="right", fontsize=6)
        ax.set(
            ylabel="prior entropy H(p(z|h)) [nats]",
            title="prior entropy, covered (white) vs new ground (orange)\n"
            "boxes: per-step quartiles; squares: mean +- SEM",
        )
        fig.tight_layout()
        fig.savefig(out / "entropy_new_vs_seen.png", dpi=120)
        plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("logdirs", nargs="+", type=pathlib.Path)
    parser.add_argument("--out", type=pathlib.Path, required=True)
    parser.add_argument("--episodes", type=int, default=5, help="newest episodes used (default 5)")
    parser.add_argument("--sequences", type=int, default=16, help="open-loop windows (default 16)")
    parser.add_argument("--length", type=int, default=64, help="open-loop window length (default 64)")
    parser.add_argument("--context", type=int, default=5, help="observed steps per window (default 5)")
    parser.add_argument("--states", type=int, default=32, help="planning calls for the candidate statistics")
    parser.add_argument("--curve-points", type=int, default=3, help="logs averaged at each end of a curve")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--merge",
        action="store_true",
        help="keep the runs of an existing <out>/diagnosis.json that are not diagnosed again",
    )
    args = parser.parse_args(argv)
    torch.set_flush_denormal(True)
    args.out.mkdir(parents=True, exist_ok=True)
    results = {}
    saved = args.out / "diagnosis.json"
    if args.merge and saved.exists():
        results = json.loads(saved.read_text())
        kept = sorted(set(results) - {run_name(logdir) for logdir in args.logdirs})
        print(f"kept from {saved}: {', '.join(kept) or 'none'}", file=sys.stderr)
    for logdir in args.logdirs:
        try:
            results[run_name(logdir)] = diagnose(logdir, args)
        except tools.ConfigError as error:
            print(f"error: {error}", file=sys.stderr)
            return 1
        print(f"diagnosed {run_name(logdir)}", file=sys.stderr)
    plot(results, args.out)
    for r in results.values():  # the box plot's per-step samples, kept so that a --merge can redraw them
        for key in [k for k in (r["entropy_signal"] or {}) if k.startswith("_")]:
            r["entropy_signal"][key] = [round(float(x), 4) for x in r["entropy_signal"][key]]
    saved.write_text(json.dumps(results, indent=1))
    rows = [flat_row(name, r) for name, r in results.items()]
    columns = list(dict.fromkeys(k for row in rows for k in row))
    with open(args.out / "diagnosis.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {args.out}/diagnosis.json, diagnosis.csv, open_loop_error.png, entropy_new_vs_seen.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
