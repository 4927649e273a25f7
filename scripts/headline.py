"""The maze campaigns' headline table, from committed ``metrics.jsonl`` files alone.

    python scripts/headline.py ROOT [--common_steps | --until STEP] [--baseline dreamer]

``ROOT`` holds ``<experiment>/<task>/<method>/<seed>/metrics.jsonl`` (the experiment runner's
layout; ``results/cpu/runs``, ``results/small/runs``). Per task and method, mean +- SEM over seeds:

- the final episode length, success (the share of episodes that found every box: finished
  mazes), map coverage, visited fraction, boxes found and return: each seed's mean over its last
  10% of training episodes (as ``scripts/plot.py``'s final table);
- ``x <baseline>``: the method's mean final coverage and episode length over the baseline
  method's (base Dreamer) on the same task;
- a random policy's values: each base-Dreamer seed's prefill episodes (the episodes that end
  within ``prefill`` steps act uniformly at random; counted from the baseline's runs only, so that
  each seed's random episodes count once);
- the planner's replan rate and plan length over its first and last five planning episodes;
- the meta-critic's explained variance of its returns, mean over the first and the last 10% of
  the logs that report it (``meta_explained_variance``);
- the planner's share of the wall-clock time per env step: each log's planning calls x median
  call latency over the log interval's wall-clock time (frames / fps);
- ``eval_map_coverage`` and ``eval_success``: the mean over the last four training-time
  evaluations (``eval_every``; the actor's mode, without the planner unless ``eval_plan``). They
  ask whether a run's weights, not its training policy, explore: the same actor with and
  without the planner's data behind it.

``--common_steps``: every run's final window ends at the last episode step that the task's
shortest run reached, so runs that a ``time_budget`` stopped at different steps are compared at
equal experience (the column ``until_step`` says where).

``--until STEP``: every run's final window ends at its last episode up to ``STEP``; runs whose
last episode ends before ``STEP`` are left out of the table and named under it (for a comparison at
more experience than the shortest run has, beside the ``--common_steps`` one over every run).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import statistics
import sys

FINAL_KEYS = ("episode_length", "success", "map_coverage", "visited_fraction", "boxes_found", "episode_return")
PLANNER_KEYS = (
    "replan_rate_start",
    "replan_rate_end",
    "plan_length_start",
    "plan_length_end",
    "meta_ev_start",
    "meta_ev_end",
    "planner_share",
)
EVAL_KEYS = ("eval_map_coverage", "eval_success")
EVAL_LOGS = 4  # evaluations averaged; on maze_cpu (every 5k steps, 3 episodes) 12 episodes over 20k steps
RATIO_KEYS = ("map_coverage", "episode_length", "eval_map_coverage")


def mean_sem(values) -> str:
    values = [v for v in values if v is not None and math.isfinite(v)]
    if not values:
        return "n/a"
    if len(values) == 1:
        return f"{values[0]:.3g} (1 seed)"
    sem = statistics.stdev(values) / math.sqrt(len(values))
    return f"{statistics.fmean(values):.3g} +- {sem:.2g}"


def read_rows(path: pathlib.Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def seed_summary(rows: list[dict], until: float = math.inf) -> dict[str, float]:
    """One seed's headline values from its metrics rows (``step``-ordered); episodes after step
    ``until`` are left out of the final window."""
    episodes = [r for r in rows if "episode_length" in r and r["step"] <= until]
    tail = episodes[-max(1, len(episodes) // 10) :]
    out = {k: statistics.fmean(r[k] for r in tail) for k in FINAL_KEYS if all(k in r for r in tail)}
    planned = [r for r in episodes if "plan_replan_rate" in r]
    if planned:
        for name, part in (("start", planned[:5]), ("end", planned[-5:])):
            out[f"replan_rate_{name}"] = statistics.fmean(r["plan_replan_rate"] for r in part)
            out[f"plan_length_{name}"] = statistics.fmean(r["plan_length_mean"] for r in part)
    ev = [r["meta_explained_variance"] for r in rows if "meta_explained_variance" in r and r["step"] <= until]
    if ev:
        part = max(1, len(ev) // 10)
        out["meta_ev_start"], out["meta_ev_end"] = statistics.fmean(ev[:part]), statistics.fmean(ev[-part:])
    shares, last_step = [], None
    for r in rows:
        if r["step"] > until:
            break
        if "fps" in r and "plan_calls" in r and "plan_latency_median" in r and last_step is not None:
            interval = (r["step"] - last_step) / r["fps"]
            shares.append(r["plan_calls"] * r["plan_latency_median"] / interval)
        if "fps" in r:
            last_step = r["step"]
    if shares:
        out["planner_share"] = statistics.fmean(shares)
    evals = [r for r in rows if "eval_map_coverage" in r and r["step"] <= until][-EVAL_LOGS:]
    for key in EVAL_KEYS:
        if evals and all(key in r for r in evals):
            out[key] = statistics.fmean(r[key] for r in evals)
    out["until_step"] = float(episodes[-1]["step"]) if episodes else math.nan
    return out


def config_value(run_dir: pathlib.Path, key: str) -> float | None:
    """A top-level key of the run's config.yaml (plain ``key: value`` lines), or None."""
    path = pathlib.Path(run_dir) / "config.yaml"
    if not path.exists():
        return None
    for line in path.read_text().splitlines():
        if line.startswith(f"{key}:"):
            return float(line.split(":", 1)[1])
    return None


def collect(
    root: pathlib.Path,
    common_steps: bool = False,
    baseline: str = "dreamer",
    until_step: float | None = None,
    left_out: list | None = None,
) -> dict:
    """``{(task, method): [seed summary, ...]}``, with the baseline's random prefill rows under
    ``(task, "random (prefill episodes)")``. With ``until_step``, runs that stopped before it are
    skipped and their ``<task>/<method>/<seed>`` appended to ``left_out``."""
    runs = {}
    for path in sorted(pathlib.Path(root).glob("*/*/*/*/metrics.jsonl")):
        _, task, method, _ = path.parent.relative_to(root).parts
        runs.setdefault(task, []).append((method, path))
    groups = {}
    for task, task_runs in runs.items():
        loaded = [(method, path, read_rows(path)) for method, path in task_runs]
        last = [max((r["step"] for r in rows if "episode_length" in r), default=0) for _, _, rows in loaded]
        if until_step is not None:
            until = until_step
        else:
            until = min(last) if common_steps and last else math.inf
        for (method, path, rows), run_last in zip(loaded, last):
            if until_step is not None and run_last < until_step:
                if left_out is not None:
                    left_out.append(f"{task}/{method}/{path.parent.name} (last episode at step {run_last:g})")
                continue
            groups.setdefault((task, method), []).append(seed_summary(rows, until))
            prefill = int(config_value(path.parent, "prefill") or 0)
            random_rows = [r for r in rows if "episode_length" in r and r["step"] <= prefill]
            if method == baseline and random_rows:
                groups.setdefault((task, "random (prefill episodes)"), []).append(
                    {
                        k: statistics.fmean(r[k] for r in random_rows)
                        for k in FINAL_KEYS
                        if all(k in r for r in random_rows)
                    }
                )
    return groups


def ratio(groups: dict, task: str, method: str, key: str, baseline: str) -> float | None:
    """Mean final ``key`` of ``method`` over the baseline's, on one task (None without both)."""
    mine = [s[key] for s in groups.get((task, method), []) if key in s]
    base = [s[key] for s in groups.get((task, baseline), []) if key in s]
    if not mine or not base or statistics.fmean(base) == 0:
        return None
    return statistics.fmean(mine) / statistics.fmean(base)


def table(groups: dict, keys, baseline: str | None = None) -> str:
    ratios = [f"{k} x {baseline}" for k in RATIO_KEYS] if baseline else []
    lines = [
        "| task | method | seeds | " + " | ".join([*keys, *ratios]) + " |",
        "|---|---|---|" + "---|" * (len(keys) + len(ratios)),
    ]
    for (task, method), seeds in sorted(groups.items()):
        cells = [mean_sem([s.get(k) for s in seeds]) for k in keys]
        for key in RATIO_KEYS if baseline else ():
            value = ratio(groups, task, method, key, baseline)
            cells.append("n/a" if value is None else f"{value:.2f}")
        lines.append(f"| {task} | {method} | {len(seeds)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", help="folder of <experiment>/<task>/<method>/<seed>/metrics.jsonl")
    parser.add_argument(
        "--common_steps",
        action="store_true",
        help="final windows end where the task's shortest run ends (runs a time budget cut)",
    )
    parser.add_argument(
        "--until",
        type=float,
        default=None,
        metavar="STEP",
        help="final windows end at STEP; runs that stopped before it are left out, and named",
    )
    parser.add_argument("--baseline", default="dreamer", help="the method the ratios and the random rows come from")
    args = parser.parse_args(argv)
    root = pathlib.Path(args.root)
    if not any(root.glob("*/*/*/*/metrics.jsonl")):
        print(f"headline.py: error: no <experiment>/<task>/<method>/<seed>/metrics.jsonl under {root}", file=sys.stderr)
        return 2
    if args.common_steps and args.until is not None:
        parser.error("--common_steps and --until both set where the final windows end: give one")
    left_out = []
    groups = collect(root, args.common_steps, args.baseline, args.until, left_out)
    print(table(groups, [*FINAL_KEYS, *PLANNER_KEYS, *EVAL_KEYS, "until_step"], args.baseline))
    if left_out:
        print(f"\nLeft out (stopped before step {args.until:g}): " + ", ".join(left_out) + ".")
    return 0


if __name__ == "__main__":
    sys.exit(main())
