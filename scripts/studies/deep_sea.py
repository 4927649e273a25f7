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

Writes ``<out>/deep_sea.json`` (per run), ``<out>/deep_sea.csv`` (one row per run) and
``<out>/heatmaps.png`` (visits and mean prior entropy per cell over every stored episode, a row per run).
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

PAST_END = -1          # the cell of Deep Sea's all-zero observation after the last row
BAD_SHARE = 0.9        # bsuite's find_solution threshold on total_bad_episodes / episode
FORGIVENESS = 100      # bsuite's score: solved before episode 2^N + 100 beats dithering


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
    return {"episodes": int(episodes[-1]), "treasures": int(found[-1]),
            "first_treasure": int(episodes[treasure[0]]) if len(treasure) else None,
            "solved_episode": int(episodes[solved[0]]) if len(solved) else None,
            "bad_share_final": float(bad[-1] / episodes[-1])}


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
    prior = {**prior, "stoch": wm.rssm.get_dist(prior).mode()}     # observe's priors carry no sample
    decoded = wm.heads["decoder"](wm.rssm.get_feat(prior))["vector"].mode()
    one_step = cells(decoded.cpu().numpy())[:, 1:] == truth[:, 1:]
    open_loop = cells(wm.open_loop(data, context=1)["vector"].cpu().numpy())[:, 1:] == truth[:, 1:]
    return {"one_step": float(one_step.mean()), "open_loop": float(open_loop.mean()),
            "open_loop_by_step": open_loop.mean(0).round(4).tolist(), "post": post}


@torch.no_grad()
def entropy_toward_unknown(agent, episodes: list[dict], post: dict, size: int, mapping: np.ndarray,
                           taken: np.ndarray, past_end_steps: int = 6, seed: int = 0) -> dict[str, object]:
    """Both actions imagined one step from the posterior at every visited cell of ``episodes``
    (``post``: their posteriors ``[B, T]``): H(p(z | h)) and the predicted cell after transitions the
    replay holds against ones it does not; and H past the episode's end. Also the mean prior entropy
    per cell along the episodes (``[N, N]``, NaN where never visited)."""
    wm = agent.world_model
    rssm = wm.rssm
    data = _stack(episodes)
    where = cells(data["vector"])
    first = {}                                      # cell -> (episode, step) of one visit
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
        if taken[row, column].sum() == 1:           # one action seen, the other not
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

    return {"entropy_seen": mean(seen_h), "entropy_unseen": mean(unseen_h),
            "transitions_seen": len(seen_h), "transitions_unseen": len(unseen_h),
            "unseen_higher_share": mean([float(h) for h in higher]), "cells_with_both": len(higher),
            "predicted_seen": mean([float(x) for x in seen_ok]), "predicted_unseen": mean([float(x) for x in unseen_ok]),
            "entropy_along_episodes": float(along[:, 1:-1].mean()), "entropy_past_end": [round(x, 4) for x in after],
            "entropy_per_cell": per_cell.reshape(size, size)}


# ---------------------------------------------------------------------------- one run

def read_bsuite_csv(logdir: pathlib.Path) -> list[dict]:
    files = sorted((logdir / "bsuite").glob("*.csv"))
    if not files:
        return []
    with open(files[0]) as handle:
        return list(csv.DictReader(handle))


def study(logdir: pathlib.Path, episodes_for_model: int) -> dict:
    config, agent, episodes = dreamer.load_run(logdir)
    env = bsuite_suite.BSuite(config.task.removeprefix("bsuite_"))
    size = int(env.raw._size)
    mapping = np.asarray(env.raw._action_mapping)
    if not episodes:
        raise tools.ConfigError(f"{logdir} has no stored episodes (train_eps/)")
    counts = visit_counts(episodes, size)
    taken = transitions_taken(episodes, size)
    result = {"logdir": str(logdir), "task": config.task, "size": size, "seed": int(config.seed),
              "use_plan": bool(config.use_plan), "expl_behavior": config.expl_behavior}
    result.update(bsuite_solution(read_bsuite_csv(logdir)))
    solved = result.get("solved_episode")
    result["beats_dithering"] = bool(solved is not None and solved < 2 ** size + FORGIVENESS)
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
    result["visits"] = counts.tolist()
    result["entropy_per_cell"] = np.round(signal["entropy_per_cell"], 4).tolist()
    return result


def run_name(result: dict) -> str:
    method = "plan" if result["use_plan"] else {"random": "random", "plan2explore": "plan2explore"}.get(
        result["expl_behavior"], "dreamer")
    return f"N{result['size']}/{method}/{result['seed']}"


def flat_row(result: dict) -> dict[str, object]:
    entropy, accuracy = result["entropy"], result["next_cell"]
    return {"run": run_name(result), "episodes": result["episodes"], "treasures": result["treasures"],
            "first_treasure": result["first_treasure"], "solved_episode": result["solved_episode"],
            "beats_dithering": result["beats_dithering"], "cells_visited": round(result["cells_visited"], 4),
            "transitions_taken": round(result["transitions_taken"], 4),
            "next_cell_one_step": round(accuracy["one_step"], 4), "next_cell_open_loop": round(accuracy["open_loop"], 4),
            "entropy_seen": entropy["entropy_seen"], "entropy_unseen": entropy["entropy_unseen"],
            "unseen_higher_share": entropy["unseen_higher_share"], "cells_with_both": entropy["cells_with_both"],
            "predicted_unseen": entropy["predicted_unseen"], "entropy_along": round(entropy["entropy_along_episodes"], 4),
            "entropy_past_end_mean": round(float(np.mean(entropy["entropy_past_end"])), 4)}


def plot(results: list[dict], out: pathlib.Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 2, figsize=(7, 3.2 * len(results)), squeeze=False)
    for (left, right), result in zip(axes, results):
        visits = np.asarray(result["visits"], float)
        shown = np.where(reachable(result["size"]), np.log10(visits + 1), np.nan)
        image = left.imshow(shown, cmap="viridis")
        fig.colorbar(image, ax=left, label="log10(visits + 1)")
        left.set_title(f"{run_name(result)}: visits ({result['treasures']} treasures)", fontsize=9)
        image = right.imshow(np.asarray(result["entropy_per_cell"], float), cmap="magma")
        fig.colorbar(image, ax=right, label="H(p(z|h)) [nats]")
        right.set_title("prior entropy per cell (newest episodes)", fontsize=9)
        for axis in (left, right):
            axis.set_xlabel("column")
            axis.set_ylabel("row")
    fig.tight_layout()
    fig.savefig(out / "heatmaps.png", dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=pathlib.Path, help="run directories of bsuite_deep_sea_<N> tasks")
    parser.add_argument("--out", type=pathlib.Path, required=True)
    parser.add_argument("--episodes", type=int, default=50, help="newest episodes the world model is read on")
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    results = []
    for logdir in args.runs:
        try:
            results.append(study(logdir, args.episodes))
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
