"""How often does the learning test's run pass its bar, with the real actor and with a frozen one?

Runs tests/test_training.py's PushRight configuration (``LEARN_ARGS``, through the test's own
``push_right_final_return``) for each seed, once with the actor learning and once with
``--actor.lr 0`` (the control), one run at a time in this process, and writes every final eval
return to a JSON file (rewritten after each run; a rerun skips the runs already there).

    OMP_NUM_THREADS=1 .venv/bin/python scripts/tests_learning/measure_push_right.py \
        --seeds 0-9 --out results/tests_learning/push_right_10seeds.json

Then ``--summary`` prints, for a few bars, how many seeds pass with each actor. ``--extra`` and
``--real-only`` screen a variant of the configuration (results/tests_learning/README.md).
"""

import argparse
import json
import pathlib
import platform
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tests import test_training  # noqa: E402  (the test's configuration, not a copy of it)


def seed_list(text: str) -> list[int]:
    if "-" in text:
        low, high = text.split("-")
        return list(range(int(low), int(high) + 1))
    return [int(s) for s in text.split(",")]


def cpu_model() -> str:
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def summary(runs: list[dict]) -> str:
    lines = []
    for bar in sorted({20.0, 25.0, test_training.LEARN_BAR, 35.0, 40.0}):
        for frozen in (False, True):
            chosen = [r for r in runs if r["frozen_actor"] == frozen]
            passed = sum(r["final_return"] > bar for r in chosen)
            mark = "  (the test's bar)" if bar == test_training.LEARN_BAR else ""
            lines.append(f"bar {bar:>4}: {'frozen' if frozen else 'real  '} actor passes {passed}/{len(chosen)}{mark}")
    for frozen in (False, True):
        chosen = sorted((r for r in runs if r["frozen_actor"] == frozen), key=lambda r: r["seed"])
        lines.append(
            f"{'frozen' if frozen else 'real  '}: " + ", ".join(f"{r['seed']}:{r['final_return']:.1f}" for r in chosen)
        )
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="0-9", help="e.g. 0-9 or 1,2,3")
    parser.add_argument("--out", default=str(ROOT / "results/tests_learning/push_right_10seeds.json"))
    parser.add_argument("--summary", action="store_true", help="print the pass counts of --out and exit")
    parser.add_argument("--extra", default="", help="more overrides after the test's, e.g. '--steps 1200' (a variant)")
    parser.add_argument("--real-only", action="store_true", help="skip the frozen-actor runs (screening a variant)")
    args = parser.parse_args()
    out = pathlib.Path(args.out)
    record = (
        json.loads(out.read_text())
        if out.exists()
        else {
            "config": ["tiny", *test_training.PUSH_RIGHT, *test_training.LEARN_ARGS],
            "extra": args.extra.split(),
            "cpu": cpu_model(),
            "runs": [],
        }
    )
    if record.get("extra", []) != args.extra.split() and not args.summary:
        raise SystemExit(f"{out} holds runs with --extra {' '.join(record.get('extra', []))!r}; use another --out")
    if args.summary:
        print(summary(record["runs"]))
        return
    done = {(r["seed"], r["frozen_actor"]) for r in record["runs"]}
    for seed in seed_list(args.seeds):
        for frozen in (False,) if args.real_only else (False, True):
            if (seed, frozen) in done:
                continue
            started = time.perf_counter()
            with tempfile.TemporaryDirectory() as logdir:
                final = test_training.push_right_final_return(
                    pathlib.Path(logdir) / "run", seed, frozen_actor=frozen, extra=args.extra.split()
                )
            seconds = time.perf_counter() - started
            record["runs"].append(
                {"seed": seed, "frozen_actor": frozen, "final_return": final, "wall_seconds": round(seconds, 1)}
            )
            out.write_text(json.dumps(record, indent=1) + "\n")
            print(f"seed {seed} {'frozen' if frozen else 'real'}: {final:.2f} ({seconds:.0f} s)", flush=True)
    print(summary(record["runs"]))


if __name__ == "__main__":
    main()
