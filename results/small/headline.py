"""The headline numbers of results/small/README.md, from the committed metrics.jsonl files.

    python results/small/headline.py [results/small/runs]

Per task and method, over seeds (mean +- SEM): the final episode length, map coverage, boxes
found and return (each seed's mean over its last 10% of training episodes, as scripts/plot.py's
final table); a random policy's values from the prefill episodes of the Dreamer runs (each seed's
mean over the episodes that end within ``prefill`` steps; dreamer runs only); the replan rate and plan length over the first and the last five planning episodes;
and the planner's share of the wall-clock time per env step, from each log's planning calls x
median call latency over the log interval's wall-clock time (frames / fps).
"""

import json
import math
import pathlib
import statistics
import sys


def mean_sem(values):
    values = [v for v in values if v is not None and math.isfinite(v)]
    if not values:
        return "n/a"
    if len(values) == 1:
        return f"{values[0]:.3g} (1 seed)"
    sem = statistics.stdev(values) / math.sqrt(len(values))
    return f"{statistics.fmean(values):.3g} +- {sem:.2g}"


def seed_summary(rows):
    episodes = [r for r in rows if "episode_length" in r]
    tail = episodes[-max(1, len(episodes) // 10):]
    out = {k: statistics.fmean(r[k] for r in tail) for k in ("episode_length", "map_coverage", "boxes_found",
                                                            "episode_return", "visited_fraction")}
    planned = [r for r in episodes if "plan_replan_rate" in r]
    if planned:
        for name, part in (("start", planned[:5]), ("end", planned[-5:])):
            out[f"replan_rate_{name}"] = statistics.fmean(r["plan_replan_rate"] for r in part)
            out[f"plan_length_{name}"] = statistics.fmean(r["plan_length_mean"] for r in part)
    shares, last_step = [], None
    for r in rows:
        if "fps" in r and "plan_calls" in r and "plan_latency_median" in r and last_step is not None:
            interval = (r["step"] - last_step) / r["fps"]
            shares.append(r["plan_calls"] * r["plan_latency_median"] / interval)
        if "fps" in r:
            last_step = r["step"]
    if shares:
        out["planner_share"] = statistics.fmean(shares)
    return out


def config_value(run_dir, key):
    """A top-level key of the run's config.yaml (plain ``key: value`` lines), or None."""
    path = pathlib.Path(run_dir) / "config.yaml"
    if not path.exists():
        return None
    for line in path.read_text().splitlines():
        if line.startswith(f"{key}:"):
            return float(line.split(":", 1)[1])
    return None


def main(root):
    root = pathlib.Path(root)
    groups = {}
    for path in sorted(root.glob("*/*/*/*/metrics.jsonl")):
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        experiment, task, method, seed = path.parent.relative_to(root).parts
        groups.setdefault((task, method), []).append(seed_summary(rows))
        prefill = int(config_value(path.parent, "prefill") or 0)
        random_rows = [r for r in rows if "episode_length" in r and r["step"] <= prefill]
        # Base Dreamer's prefill episodes act uniformly at random (counted from the dreamer runs
        # only, so that each seed's random episodes count once).
        if method == "dreamer" and random_rows:
            groups.setdefault((task, "random (prefill episodes)"), []).append(
                {k: statistics.fmean(r[k] for r in random_rows) for k in ("episode_length", "map_coverage",
                                                                        "visited_fraction", "boxes_found",
                                                                        "episode_return")})
    keys = ["episode_length", "map_coverage", "visited_fraction", "boxes_found", "episode_return",
            "replan_rate_start", "replan_rate_end", "plan_length_start", "plan_length_end", "planner_share"]
    print("| task | method | seeds | " + " | ".join(keys) + " |")
    print("|---|---|---|" + "---|" * len(keys))
    for (task, method), seeds in sorted(groups.items()):
        cells = [mean_sem([s.get(k) for s in seeds]) for k in keys]
        print(f"| {task} | {method} | {len(seeds)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else pathlib.Path(__file__).parent / "runs")
