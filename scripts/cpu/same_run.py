"""Are two runs the same training? Compare their metrics.jsonl value by value, up to the last step
both logged, leaving out what measures speed (fps, updates_per_second, latencies, elapsed time).

    python scripts/cpu/same_run.py A/metrics.jsonl B/metrics.jsonl

Prints how many (step, metric) values both logged, how many differ and which metrics those are.
Exit status 0 when every compared value is equal, 1 otherwise. Seeded CPU runs of this library
with the same config and code on one thread are bit-reproducible (results/cpu/README.md).
"""

from __future__ import annotations

import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "scripts"))
import plot  # noqa: E402

# Wall-clock figures: they differ between any two runs, whatever they trained.
SPEED = ("fps", "updates_per_second", "elapsed_seconds", "plan_latency_mean", "plan_latency_median", "plan_ppo_seconds")


def values(path: pathlib.Path) -> dict[tuple[float, str], float]:
    """``{(step, metric): value}`` of every number in a metrics.jsonl (speed metrics left out), read
    as plot.py reads it: a line still being written is skipped, a resumed run's replaced lines dropped."""
    found = {}
    for record in plot.read_metrics(path):
        for key, value in record.items():
            if key != "step" and key not in SPEED and isinstance(value, (int, float)):
                found[(float(record["step"]), key)] = float(value)
    return found


def compare(a: dict, b: dict) -> tuple[int, list[tuple[float, str]], float]:
    """-> (values compared, the (step, metric) pairs that differ, the last step compared)."""
    last = min(max((s for s, _ in a), default=0.0), max((s for s, _ in b), default=0.0))
    common = [k for k in a if k in b]  # a step both logged is at most ``last``
    return len(common), sorted(k for k in common if a[k] != b[k]), last


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    count, differ, last = compare(values(pathlib.Path(args[0])), values(pathlib.Path(args[1])))
    print(
        f"{count} values compared up to step {last:.0f}; {len(differ)} differ"
        + (f": {', '.join(sorted({m for _, m in differ}))} (first at step {differ[0][0]:.0f})" if differ else "")
    )
    return 0 if count and not differ else 1


if __name__ == "__main__":
    sys.exit(main())
