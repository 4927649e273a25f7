"""The policies of one run's weights side by side, from ``scripts/evaluate.py --out`` files.

    python scripts/cpu/evaluation/table.py results/cpu/evaluation/*.json

Per run and policy: episodes, then mean +- SEM over episodes of the map coverage, boxes found and
success. Every policy of a run plays the same env seeds (evaluate.py's default: the run's seed +
10**6 + i), so each policy is also given as a paired difference from the run's sampled actor (the
policy base Dreamer trains with): the mean over episodes of (this policy - sampled actor) on the
same maze, +- its SEM. Files of one run must share their env seeds; mixed seeds are an error.
"""

from __future__ import annotations

import json
import math
import pathlib
import statistics
import sys

KEYS = ("map_coverage", "boxes_found", "success")
ORDER = ("sampled actor", "greedy actor", "planner", "planner replanning every step")
BASELINE = "sampled actor"


def mean_sem(values: list[float]) -> str:
    if len(values) < 2:
        return f"{values[0]:.3f}" if values else "n/a"
    return f"{statistics.fmean(values):.3f} +- {statistics.stdev(values) / math.sqrt(len(values)):.3f}"


def load(paths) -> dict[str, dict[str, dict]]:
    """``{run: {policy: result}}``, the run named by the last two parts of its logdir (method/seed)."""
    runs: dict[str, dict[str, dict]] = {}
    for path in paths:
        result = json.loads(pathlib.Path(path).read_text())
        run = "/".join(pathlib.Path(result["logdir"]).parts[-2:])
        runs.setdefault(run, {})[result["policy"]] = result
    for run, policies in runs.items():
        seeds = {(r["seed"], r["episodes"]) for r in policies.values()}
        if len(seeds) > 1:
            raise SystemExit(
                f"table.py: {run}'s files played different env seeds {sorted(seeds)}: rerun them "
                f"with one --seed and --episodes, so that the policies meet the same mazes"
            )
    return runs


def table(runs: dict[str, dict[str, dict]]) -> str:
    lines = [
        "| run | policy | episodes | " + " | ".join(KEYS) + f" | coverage - {BASELINE} (paired) |",
        "|---|---|---|" + "---|" * (len(KEYS) + 1),
    ]
    for run in sorted(runs):
        policies = runs[run]
        base = policies.get(BASELINE)
        for policy in sorted(policies, key=lambda p: ORDER.index(p) if p in ORDER else len(ORDER)):
            episodes = policies[policy]["per_episode"]
            cells = [mean_sem([e[k] for e in episodes if k in e]) for k in KEYS]
            if base is None or policy == BASELINE:
                paired = "n/a" if base is None else "0"
            else:
                paired = mean_sem(
                    [e["map_coverage"] - b["map_coverage"] for e, b in zip(episodes, base["per_episode"])]
                )
            lines.append(f"| {run} | {policy} | {len(episodes)} | " + " | ".join(cells) + f" | {paired} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    paths = sys.argv[1:] if argv is None else argv
    if not paths:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    print(table(load(paths)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
