"""A run's memory over its training, from its own metrics: is it flat after prefill?

    python scripts/studies/memory_curve.py LABEL=RUN/metrics.jsonl [LABEL=...] [--prefill-frames N] \\
        [--out results/soak/memory.png]

Reads ``memory_rss_gib`` (resident memory) and ``replay_gib`` (the stored steps) of every periodic
log and prints, per run, the memory at the first log after ``--prefill-frames`` (default: the
first log whose memory is at least its prefill plateau plus 10%, i.e. after the first update
allocated its working set), the last, the largest, and the growth past the first as a share of it,
with and without the replay's growth. Draws both curves when ``--out`` is given.
"""

from __future__ import annotations

import argparse
import json
import pathlib


def read(path: pathlib.Path) -> list[tuple[float, float, float]]:
    """``[(frames, rss GiB, replay GiB)]`` of the logs that carry memory."""
    rows = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:  # a line cut by a kill
            continue
        if "memory_rss_gib" in record:
            rows.append((float(record["step"]), float(record["memory_rss_gib"]), float(record.get("replay_gib", 0.0))))
    return rows


def summary(rows: list[tuple[float, float, float]], prefill_frames: float | None) -> dict[str, float]:
    if prefill_frames is None:  # the first log past the prefill plateau (the first update's working set)
        plateau = rows[0][1]
        start = next((i for i, r in enumerate(rows) if r[1] >= 1.1 * plateau), 0)
    else:
        start = next((i for i, r in enumerate(rows) if r[0] >= prefill_frames), 0)
    first, last = rows[start], rows[-1]
    peak = max(r[1] for r in rows[start:])
    growth = (last[1] - first[1]) / first[1]
    unexplained = (last[1] - first[1] - (last[2] - first[2])) / first[1]
    return {
        "from_frames": first[0],
        "to_frames": last[0],
        "first_gib": first[1],
        "last_gib": last[1],
        "peak_gib": peak,
        "growth": growth,
        "growth_beyond_replay": unexplained,
        "logs": len(rows) - start,
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="LABEL=path/to/metrics.jsonl")
    parser.add_argument("--prefill-frames", type=float, default=None)
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args(argv)
    curves = {}
    for item in args.runs:
        label, _, path = item.partition("=")
        rows = read(pathlib.Path(path))
        if not rows:
            raise SystemExit(f"{path}: no log carries memory_rss_gib (a run from before the field?)")
        curves[label] = rows
        s = summary(rows, args.prefill_frames)
        print(
            f"{label}: {s['first_gib']:.3f} GiB at {s['from_frames']:,.0f} frames -> {s['last_gib']:.3f} at "
            f"{s['to_frames']:,.0f} (peak {s['peak_gib']:.3f}; {s['logs']} logs): {100 * s['growth']:+.1f}%, "
            f"{100 * s['growth_beyond_replay']:+.1f}% beyond the replay's growth"
        )
    if args.out:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        for label, rows in curves.items():
            (line,) = ax.plot([r[0] for r in rows], [r[1] for r in rows], label=f"{label}: resident")
            ax.plot(
                [r[0] for r in rows], [r[2] for r in rows], ls=":", color=line.get_color(), label=f"{label}: replay"
            )
        ax.set_xlabel("frames")
        ax.set_ylabel("GiB")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        args.out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.out, dpi=100)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
