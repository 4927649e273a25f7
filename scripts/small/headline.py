"""The headline numbers of results/small/README.md, from the committed metrics.jsonl files.

    python scripts/small/headline.py [results/small/runs]

Per task and method, over seeds (mean +- SEM): the final episode length, map coverage, boxes
found and return (each seed's mean over its last 10% of training episodes, as scripts/plot.py's
final table); a random policy's values from the prefill episodes of the Dreamer runs (each seed's
mean over the episodes that end within ``prefill`` steps; dreamer runs only); the replan rate and plan length over the first and the last five planning episodes;
and the planner's share of the wall-clock time per env step, from each log's planning calls x
median call latency over the log interval's wall-clock time (frames / fps). The computation is
``scripts/headline.py``'s (which adds the ratios to base Dreamer, the meta-critic's explained
variance and ``--common_steps``); this script prints the columns this study reported.
"""

import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]  # the repository
sys.path.insert(0, str(ROOT / "scripts"))  # ahead of this folder: scripts/headline.py

import headline  # noqa: E402

COLUMNS = [
    "episode_length",
    "map_coverage",
    "visited_fraction",
    "boxes_found",
    "episode_return",
    "replan_rate_start",
    "replan_rate_end",
    "plan_length_start",
    "plan_length_end",
    "planner_share",
]

if __name__ == "__main__":
    root = sys.argv[1] if len(sys.argv) > 1 else ROOT / "results" / "small" / "runs"
    print(headline.table(headline.collect(pathlib.Path(root)), COLUMNS))
