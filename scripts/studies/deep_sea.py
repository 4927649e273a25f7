"""Deep Sea runs, read the way bsuite reads them and the way the planner sees them.

    python scripts/studies/deep_sea.py runs/deep_sea/deep_sea/deep_sea_10/*/* --out results/deep_sea

For each run directory (config.yaml, checkpoint.pt, train_eps/, bsuite/*.csv) of a ``bsuite_deep_sea_<N>``
task:

* **bsuite's numbers**, from the run's own bsuite CSV: episodes, treasures found (``denoised_return``),
  the first episode with the treasure, and bsuite's "solved" episode: the first at which the share of
  bad episodes (``total_bad_episodes / episode``, an episode that leaves the diagonal) drops below 0.9,
  the criterion of ``bsuite/experiments/deep_sea/analysis.py:find_solution`` (re-stated here: that
  module needs pandas < 2 and plotnine), and whether that beats dithering (solved before episode
  2^N + 100, bsuite's ``score``).
* **Coverage**: visits per cell over every stored episode, the share of the grid's reachable cells
  (column <= row) ever visited, and the share of the 2 x reachable (cell, action) transitions taken.
* **World model**: on the newest ``--episodes`` episodes, the next cell the prior predicts one step
  ahead (the decoder on feat(prior_t), filtered up to t - 1) and open loop from the first
  observation with the recorded actions; a predicted cell is the decoded vector's argmax, or "past
  the end" (Deep Sea's all-zero last observation) when its largest entry is below 0.5.
* **Does the prior's entropy point to the unknown?** From the posterior at each cell any stored
  episode visited (every episode filtered with the final weights), both
  actions imagined one step: H(p(z | h)) after a transition the replay holds (seen) against one it
  does not (unseen), the share of cells with one of each where the unseen one is higher, and the
  cell the model predicts for each (seen transitions: near exact; unseen: a guess, Deep Sea's action
  meaning is random per cell). Then H past the episode's end: from each final posterior, 6 imagined
  steps with random actions (no training sequence goes past an end; the planner's H = 16 does for
  every N < 16).
* **Does the planner's choice steer there?** ``--planner-calls`` of the run's own planning call (its N,
  H, score weights and task actor; a run without the planner: what it would choose) from stored
  states; each candidate's path under the true dynamics scored by the mean log(1 + visits) of the cells
  it enters: the chosen plan against the candidates' mean (:func:`planner_steering`); for the paper's
  plain sum over the H steps and, on the same candidates, for the sum weighted by the continue head's
  survival probability (``plan_continue_weight``), which leaves out what is imagined past the end.

Writes ``<out>/deep_sea.json`` (per run), ``<out>/deep_sea.csv`` (one row per run), ``<out>/heatmaps_visits.png``
and ``<out>/heatmaps_entropy.png`` (visits and mean prior entropy per cell over every stored episode; a row
per size and method, a column per seed) and ``<out>/treasures.png`` (bsuite's log: treasures against episodes).
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import sys

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import dreamer  # noqa: E402
import replay as replay_lib  # noqa: E402
import tools  # noqa: E402
from envs import bsuite_suite  # noqa: E402

PAST_END = -1  # the cell of Deep Sea's all-zero observation after the last row
BAD_SHARE = 0.9  # bsuite's find_solution threshold on total_bad_episodes / episode
FORGIVENESS = 100  # bsuite's score: solved before episode 2^N + 100 beats dithering


# ---------------------------------------------------------------------------- pure functions


def cells(vectors: np.ndarray, threshold: float = 0.5) -> np.ndarray:
    """``[..., N*N]`` one-hot (or decoded) cells -> ``[...]`` int: argmax, or PAST_END where the
    largest entry is below ``threshold`` (Deep Sea's null observation)."""
    vectors = np.asarray(vectors)
    index = vectors.argmax(-1)
    return np.where(vectors.max(-1) >= threshold, index, PAST_END)


def visit_counts(episodes: list[dict], size: int) -> np.ndarray:
    """Steps spent in each cell over ``episodes`` -> ``[N, N]`` int (the null observation not counted)."""
    counts = np.zeros(size * size, np.int64)
    for episode in episodes:
        where = cells(episode["vector"])
        np.add.at(counts, where[where >= 0], 1)
    return counts.reshape(size, size)


def transitions_taken(episodes: list[dict], size: int) -> np.ndarray:
    """``[N, N, 2]`` bool: action index ``a`` was taken in cell ``(r, c)`` in some episode. A stored
    step's action is the one that led to it (the first step's is zero), so the action taken at
    step t is ``action[t + 1]``."""
    taken = np.zeros((size * size, 2), bool)
    for episode in episodes:
        where = cells(episode["vector"])[:-1]
        actions = np.asarray(episode["action"])[1:].argmax(-1)
        keep = where >= 0
        taken[where[keep], actions[keep]] = True
    return taken.reshape(size, size, 2)


def reachable(size: int) -> np.ndarray:
    """``[N, N]`` bool: the cells an agent can be in (column <= row)."""
    return np.tril(np.ones((size, size), bool))


def next_cell(size: int, mapping: np.ndarray, row: int, column: int, action: int) -> int:
    """Deep Sea's deterministic step (bsuite's ``_step``): the flat cell, or PAST_END after the last row."""
    right = action == mapping[row, column]
    column = min(column + 1, size - 1) if right else max(column - 1, 0)
    return PAST_END if row + 1 >= size else (row + 1) * size + column


def bsuite_solution(rows: list[dict]) -> dict[str, float | int | bool | None]:
    """bsuite's reading of a run's CSV rows (``episode``, ``total_bad_episodes``, ``denoised_return``):
    ``solved_episode`` is the first episode whose share of bad episodes is below 0.9 (None if none);
    ``beats_dithering``: solved before episode 2^N + 100 (needs ``size``)."""
    if not rows:
        return {"episodes": 0, "treasures": 0, "first_treasure": None, "solved_episode": None}
    episodes = np.array([int(r["episode"]) for r in rows])
    bad = np.array([float(r["total_bad_episodes"]) for r in rows])
    found = np.array([float(r["denoised_return"]) for r in rows])
    solved = np.flatnonzero(bad / episodes < BAD_SHARE)
    treasure = np.flatnonzero(found > 0)
    return {
        "episodes": int(episodes[-1]),
        "treasures": int(found[-1]),
        "first_treasure": int(episodes[treasure[0]]) if len(treasure) else None,
        "solved_episode": int(episodes[solved[0]]) if len(solved) else None,
        "bad_share_final": float(bad[-1] / episodes[-1]),
    }


# ---------------------------------------------------------------------------- the model's view


def _stack(episodes: list[dict]) -> dict[str, np.ndarray]:
    """Episodes of one length -> ``{key: [B, T, ...]}`` (Deep Sea's all last N + 1 steps)."""
    batches = [replay_lib.episode_batch(e) for e in episodes]
    return {k: np.concatenate([b[k] for b in batches]) for k in batches[0]}


@torch.no_grad()
def prediction_accuracy(agent, episodes: list[dict]) -> dict[str, object]:
    """One-step and open-loop next-cell accuracy on ``episodes`` (see the module docstring)."""
    wm = agent.world_model
    data = wm.preprocess(agent.to_tensors(_stack(episodes)))
    truth = cells(data["vector"].cpu().numpy())
    post, prior = wm.rssm.observe(wm.encoder(data), data["action"], data["is_first"])
    prior = {**prior, "stoch": wm.rssm.get_dist(prior).mode()}  # observe's priors carry no sample
    decoded = wm.heads["decoder"](wm.rssm.get_feat(prior))["vector"].mode()
    one_step = cells(decoded.cpu().numpy())[:, 1:] == truth[:, 1:]
    open_loop = cells(wm.open_loop(data, context=1)["vector"].cpu().numpy())[:, 1:] == truth[:, 1:]
    return {
        "one_step": float(one_step.mean()),
        "open_loop": float(open_loop.mean()),
        "open_loop_by_step": open_loop.mean(0).round(4).tolist(),
        "post": post,
    }


@torch.no_grad()
def entropy_toward_unknown(
    agent,
    episodes: list[dict],
    post: dict,
    size: int,
    mapping: np.ndarray,
    taken: np.ndarray,
    past_end_steps: int = 6,
    seed: int = 0,
) -> dict[str, object]:
    """Both actions imagined one step from the posterior at every visited cell of ``episodes``
    (``post``: their posteriors ``[B, T]``): H(p(z | h)) and the predicted cell after transitions the
    replay holds against ones it does not; and H past the episode's end. Also the mean prior entropy
    per cell along the episodes (``[N, N]``, NaN where never visited)."""
    wm = agent.world_model
    rssm = wm.rssm
    data = _stack(episodes)
    where = cells(data["vector"])
    first = {}  # cell -> (episode, step) of one visit
    for b, t in zip(*np.nonzero(where >= 0)):
        first.setdefault(int(where[b, t]), (int(b), int(t)))
    order = sorted(first)
    index_b = torch.tensor([first[c][0] for c in order])
    index_t = torch.tensor([first[c][1] for c in order])
    start = {k: v[index_b, index_t] for k, v in post.items()}
    seen_h, unseen_h, seen_ok, unseen_ok, higher = [], [], [], [], []
    entropies = {}
    for action in (0, 1):
        onehot = torch.zeros(len(order), 2, device=agent.device)
        onehot[:, action] = 1.0
        prior = rssm.img_step(start, onehot, sample=False)
        entropy = rssm.get_dist(prior).entropy().cpu().numpy()
        decoded = cells(wm.heads["decoder"](rssm.get_feat(prior))["vector"].mode().cpu().numpy())
        entropies[action] = entropy
        for i, cell in enumerate(order):
            row, column = divmod(cell, size)
            correct = decoded[i] == next_cell(size, mapping, row, column, action)
            (seen_h if taken[row, column, action] else unseen_h).append(float(entropy[i]))
            (seen_ok if taken[row, column, action] else unseen_ok).append(bool(correct))
    for i, cell in enumerate(order):
        row, column = divmod(cell, size)
        if taken[row, column].sum() == 1:  # one action seen, the other not
            seen_action = int(taken[row, column].argmax())
            higher.append(entropies[1 - seen_action][i] > entropies[seen_action][i])
    # past the end: from each episode's final posterior, random actions
    generator = torch.Generator().manual_seed(seed)
    state = {k: v[:, -1] for k, v in post.items()}
    after = []
    for _ in range(past_end_steps):
        pick = torch.randint(0, 2, (len(episodes),), generator=generator)
        state = rssm.img_step(state, torch.nn.functional.one_hot(pick, 2).float().to(agent.device), sample=False)
        after.append(float(rssm.get_dist(state).entropy().mean()))
    along = rssm.get_dist(rssm.prior_stats(post["deter"])).entropy().cpu().numpy()
    per_cell = np.full(size * size, np.nan)
    for cell in order:
        per_cell[cell] = float(along[where == cell].mean())

    def mean(values):
        return float(np.mean(values)) if values else None

    return {
        "entropy_seen": mean(seen_h),
        "entropy_unseen": mean(unseen_h),
        "transitions_seen": len(seen_h),
        "transitions_unseen": len(unseen_h),
        "unseen_higher_share": mean([float(h) for h in higher]),
        "cells_with_both": len(higher),
        "predicted_seen": mean([float(x) for x in seen_ok]),
        "predicted_unseen": mean([float(x) for x in unseen_ok]),
        "entropy_along_episodes": float(along[:, 1:-1].mean()),
        "entropy_past_end": [round(x, 4) for x in after],
        "entropy_per_cell": per_cell.reshape(size, size),
    }


def path_cells(size: int, mapping: np.ndarray, row: int, column: int, actions: np.ndarray) -> list[int]:
    """The cells a sequence of action indices visits from ``(row, column)`` under Deep Sea's true dynamics,
    up to the last row (the steps past the end visit nothing)."""
    cells_visited = []
    for action in actions:
        if row + 1 >= size:
            break
        flat = next_cell(size, mapping, row, column, int(action))
        cells_visited.append(flat)
        row, column = divmod(flat, size)
    return cells_visited


@torch.no_grad()
def planner_steering(
    agent,
    config,
    episodes: list[dict],
    post: dict,
    size: int,
    mapping: np.ndarray,
    visits: np.ndarray,
    calls: int,
    seed: int = 0,
) -> dict[str, float]:
    """Does the planner's choice head for what the agent has seen least? From ``calls`` posterior states of
    ``episodes`` (uniform over their in-grid steps), the run's own planning call (N, H, score weights, the
    task actor); each candidate's first-action-onward path under the true dynamics, scored by the mean
    log(1 + visits) of the cells it enters (``visits``: every stored episode's). ``steer``: the
    candidates' mean minus the chosen plan's (> 0: the choice goes where the agent has been less);
    ``score_visits_corr``: the correlation across candidates of score and that mean (< 0: higher scores
    for less visited paths), averaged over calls. Both for the paper's plain sum over the H steps and,
    on the same candidates, for the sum weighted by the continue head's survival probability
    (``plan_continue_weight``; ``*_continue``): which the run itself used, its config says."""
    from planner import candidates

    wm = agent.world_model
    rollout = candidates.CandidateRollout(
        config.plan_choices,
        config.plan_max_horizon,
        config.plan_reward_weight,
        config.plan_entropy_weight,
        cuda_graph=False,
        continue_weight=True,
    )
    data = _stack(episodes)
    where = cells(data["vector"])
    options = np.argwhere(where >= 0)
    rng = np.random.default_rng(seed)
    log_visits = np.log1p(visits.reshape(-1))
    kinds = ("", "_continue")
    steer, corr, below = ({k: [] for k in kinds} for _ in range(3))
    for b, t in options[rng.choice(len(options), size=min(calls, len(options)), replace=False)]:
        row, column = divmod(int(where[b, t]), size)
        if row + 1 >= size:
            continue
        start = {k: v[b : b + 1, t] for k, v in post.items()}
        result = rollout(wm.rssm, wm.heads["reward"], agent.behavior.actor, start, continue_head=wm.heads["cont"])
        actions = result.actions.argmax(-1).cpu().numpy().T  # [N, H] action indices
        novelty = np.array([log_visits[path_cells(size, mapping, row, column, a)].mean() for a in actions])
        plain = candidates.plan_scores(
            result.rewards, result.entropies, config.plan_reward_weight, config.plan_entropy_weight
        )
        for kind, scores in zip(kinds, (plain.cpu().numpy(), result.scores.cpu().numpy())):
            chosen = novelty[int(scores.argmax())]
            steer[kind].append(float(novelty.mean() - chosen))
            below[kind].append(float(chosen < novelty.mean()))
            if novelty.std() > 0 and scores.std() > 0:
                corr[kind].append(float(np.corrcoef(scores, novelty)[0, 1]))
    mean = lambda values: float(np.mean(values)) if values else None
    out = {"calls": len(steer[""])}
    for kind in kinds:
        out.update(
            {
                f"steer{kind}": mean(steer[kind]),
                f"chosen_below_mean_share{kind}": mean(below[kind]),
                f"score_visits_corr{kind}": mean(corr[kind]),
            }
        )
    return out


# ---------------------------------------------------------------------------- one run


def read_bsuite_csv(logdir: pathlib.Path) -> list[dict]:
    files = sorted((logdir / "bsuite").glob("*.csv"))
    if not files:
        return []
    with open(files[0]) as handle:
        return list(csv.DictReader(handle))


def treasure_curve(metrics_path: pathlib.Path) -> list[list[float]]:
    """``[[episode, treasures found so far], ...]`` for every episode the run logged (an episode whose
    return exceeds 0.5 found the treasure: its return is 1 minus at most 0.01)."""
    if not metrics_path.exists():
        return []
    curve, found, episode = [], 0, 0
    for line in metrics_path.read_text().splitlines():
        row = json.loads(line) if line.strip() else {}
        if "episode_return" in row:
            episode += 1
            found += row["episode_return"] > 0.5
            curve.append([episode, found])
    return curve


def study(logdir: pathlib.Path, episodes_for_model: int, planner_calls: int = 64) -> dict:
    config, agent, episodes = dreamer.load_run(logdir)
    env = bsuite_suite.BSuite(config.task.removeprefix("bsuite_"))
    size = int(env.raw._size)
    mapping = np.asarray(env.raw._action_mapping)
    if not episodes:
        raise tools.ConfigError(f"{logdir} has no stored episodes (train_eps/)")
    counts = visit_counts(episodes, size)
    taken = transitions_taken(episodes, size)
    result = {
        "logdir": str(logdir),
        "task": config.task,
        "size": size,
        "seed": int(config.seed),
        "use_plan": bool(config.use_plan),
        "plan_mpc": bool(config.plan_mpc),
        "plan_continue_weight": bool(config.plan_continue_weight),
        "expl_behavior": config.expl_behavior,
    }
    rows = read_bsuite_csv(logdir)
    result.update(bsuite_solution(rows))
    result["treasure_curve"] = treasure_curve(logdir / "metrics.jsonl") or [
        [int(r["episode"]), float(r["denoised_return"])] for r in rows
    ]  # bsuite logs log-spaced episodes only
    solved = result.get("solved_episode")
    result["beats_dithering"] = bool(solved is not None and solved < 2**size + FORGIVENESS)
    result["cells_visited"] = float((counts[reachable(size)] > 0).mean())
    result["transitions_taken"] = float(taken[reachable(size)].mean())
    whole = [e for e in episodes if len(e["vector"]) == size + 1]
    accuracy = prediction_accuracy(agent, whole[-episodes_for_model:])
    result["next_cell"] = {k: v for k, v in accuracy.items() if k != "post"}
    # every stored episode, filtered with the final model: the frontier (cells near the diagonal) is
    # visited rarely, and seldom among the newest episodes
    everything = prediction_accuracy(agent, whole)["post"]
    signal = entropy_toward_unknown(agent, whole, everything, size, mapping, taken, seed=int(config.seed))
    result["entropy"] = {k: v for k, v in signal.items() if k != "entropy_per_cell"}
    torch.manual_seed(int(config.seed))
    result["planner"] = planner_steering(
        agent, config, whole, everything, size, mapping, counts, planner_calls, seed=int(config.seed)
    )
    result["visits"] = counts.tolist()
    result["entropy_per_cell"] = np.round(signal["entropy_per_cell"], 4).tolist()
    return result


def run_name(result: dict) -> str:
    """``N<size>/<method>/<seed>``, the method named as experiments.yaml's deep_sea names it."""
    if result["use_plan"]:
        method = "mpc" if result.get("plan_mpc") else "plan"
        if result.get("plan_continue_weight"):
            method += "_continue"
    else:
        method = {"random": "random", "plan2explore": "plan2explore"}.get(result["expl_behavior"], "dreamer")
    return f"N{result['size']}/{method}/{result['seed']}"


def flat_row(result: dict) -> dict[str, object]:
    entropy, accuracy = result["entropy"], result["next_cell"]
    return {
        "run": run_name(result),
        "episodes": result["episodes"],
        "treasures": result["treasures"],
        "first_treasure": result["first_treasure"],
        "solved_episode": result["solved_episode"],
        "beats_dithering": result["beats_dithering"],
        "cells_visited": round(result["cells_visited"], 4),
        "transitions_taken": round(result["transitions_taken"], 4),
        "next_cell_one_step": round(accuracy["one_step"], 4),
        "next_cell_open_loop": round(accuracy["open_loop"], 4),
        "entropy_seen": entropy["entropy_seen"],
        "entropy_unseen": entropy["entropy_unseen"],
        "unseen_higher_share": entropy["unseen_higher_share"],
        "cells_with_both": entropy["cells_with_both"],
        "predicted_unseen": entropy["predicted_unseen"],
        "entropy_along": round(entropy["entropy_along_episodes"], 4),
        "entropy_past_end_mean": round(float(np.mean(entropy["entropy_past_end"])), 4),
        "planner_steer": result["planner"]["steer"],
        "planner_chosen_below_mean": result["planner"]["chosen_below_mean_share"],
        "planner_score_visits_corr": result["planner"]["score_visits_corr"],
        "planner_steer_continue": result["planner"]["steer_continue"],
        "planner_score_visits_corr_continue": result["planner"]["score_visits_corr_continue"],
    }


def _grid(results: list[dict]) -> tuple[list[str], list[int], dict]:
    """Rows (size and method), columns (seeds) and the result of each cell of the figures."""
    cell = {}
    for result in results:
        method_row = run_name(result).rsplit("/", 1)[0]
        cell[(method_row, result["seed"])] = result
    rows = sorted({r for r, _ in cell})
    seeds = sorted({s for _, s in cell})
    return rows, seeds, cell


def plot(results: list[dict], out: pathlib.Path) -> None:
    """``heatmaps_visits.png`` and ``heatmaps_entropy.png`` (a row per size and method, a column per seed)
    and ``treasures.png`` (treasures found against episodes, beside a uniform random walk's expectation)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, seeds, cell = _grid(results)
    for name, title, cmap in (("visits", "log10(visits + 1)", "viridis"), ("entropy", "H(p(z|h)) [nats]", "magma")):
        fig, axes = plt.subplots(
            len(rows), len(seeds), figsize=(2.6 * len(seeds) + 0.6, 2.4 * len(rows)), squeeze=False
        )
        for i, row in enumerate(rows):
            for j, seed in enumerate(seeds):
                axis = axes[i][j]
                axis.set_xticks([])
                axis.set_yticks([])
                result = cell.get((row, seed))
                if result is None:
                    axis.axis("off")
                    continue
                if name == "visits":
                    values = np.asarray(result["visits"], float)
                    values = np.where(reachable(result["size"]), np.log10(values + 1), np.nan)
                else:
                    values = np.asarray(result["entropy_per_cell"], float)
                image = axis.imshow(values, cmap=cmap)
                fig.colorbar(image, ax=axis, fraction=0.046)
                axis.set_title(f"{row}/{seed}: {result['treasures']} treasures", fontsize=8)
        fig.suptitle(f"{title} per cell", fontsize=9)  # start top-left, the treasure bottom-right
        fig.tight_layout()
        fig.savefig(out / f"heatmaps_{name}.png", dpi=90)
        plt.close(fig)
    sizes = sorted({r["size"] for r in results})
    fig, axes = plt.subplots(1, len(sizes), figsize=(4.2 * len(sizes), 3.2), squeeze=False)
    for axis, size in zip(axes[0], sizes):
        colours = {}
        for result in sorted((r for r in results if r["size"] == size), key=run_name):
            curve = result.get("treasure_curve") or []
            if not curve:
                continue
            method = run_name(result).split("/")[1]
            first = method not in colours
            colour = colours.setdefault(method, f"C{len(colours)}")
            episodes, found = zip(*curve)
            axis.step(episodes, found, where="post", color=colour, alpha=0.8, label=method if first else None)
        last = max((r["episodes"] for r in results if r["size"] == size), default=0)
        axis.plot([0, last], [0, last * 2.0**-size], "k--", lw=1, label="uniform random (expected)")
        axis.set_title(f"Deep Sea N = {size}", fontsize=9)
        axis.set_xlabel("episode")
        axis.set_ylabel("treasures found")
        axis.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "treasures.png", dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=pathlib.Path, help="run directories of bsuite_deep_sea_<N> tasks")
    parser.add_argument("--out", type=pathlib.Path, required=True)
    parser.add_argument("--episodes", type=int, default=50, help="newest episodes the world model is read on")
    parser.add_argument("--planner-calls", type=int, default=64, help="planning calls of the steering probe")
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    results = []
    for logdir in args.runs:
        try:
            results.append(study(logdir, args.episodes, args.planner_calls))
        except tools.ConfigError as error:
            print(f"skipped {logdir}: {error}", file=sys.stderr)
    if not results:
        print("no run could be read", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "deep_sea.json").write_text(json.dumps(results, indent=1))
    rows = [flat_row(r) for r in results]
    with open(args.out / "deep_sea.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    plot(results, args.out)
    for row in rows:
        print(", ".join(f"{k} {v}" for k, v in row.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
