"""One row per sizing run of results/cpu/sizing.md, from the committed files of each run.

    python scripts/cpu/sizing.py [results/cpu/sizing]       # prints the markdown table
    python scripts/cpu/sizing.py --curves [--bin 5000]      # coverage and actor std per bin of steps

A run folder holds the run's ``metrics.jsonl``, ``config.yaml``, ``done.json`` and ``time.txt``
(``/usr/bin/time -v`` of the training process: its user + system seconds are the run's
core-minutes, whatever else shared the cores), and ``diagnosis/diagnosis.json`` from
``scripts/diagnose.py`` on its final weights. Per run:

* updates and env steps at the end, core-minutes, wall minutes;
* the random policy's map coverage: the run's own prefill episodes (uniform random actions);
* map coverage, boxes and episode length over the last 10% of the training episodes (and the ratio
  of that coverage to random's: the learning bar is >= 2), and how many of those episodes ended
  before the time limit (all boxes found: the bar's other half is half of them);
* the actor's sampling noise at the end: the per-dimension std of its Gaussian, from the last
  logged ``actor_entropy`` (it starts at 0.89: the policy is as noisy as it was at initialisation
  until this falls);
* the diagnosis: the map's open-loop error against repeating the last frame, prior entropy on new
  against covered ground, the reward head's predicted new-minus-covered gap against the true one, and
  the actor's mode per action dimension (forward, strafe, turn) with the share of states where it
  sits at the bound of [-1, 1].
"""

import json
import math
import pathlib
import re
import statistics

import yaml

ROOT = pathlib.Path(__file__).resolve().parents[2]  # the repository
ACTION_DIMS = 3  # the maze's Box(-1, 1, (3,)): forward/back, strafe, turn


def actor_std(entropy: float) -> float:
    """Per-dimension std of a diagonal Gaussian actor from its logged entropy: each dimension's
    entropy is 0.5 ln(2 pi e) + ln std."""
    return math.exp(entropy / ACTION_DIMS - 0.5 * math.log(2 * math.pi * math.e))


def read_jsonl(path: pathlib.Path) -> list[dict]:
    return [json.loads(line) for line in open(path) if line.strip()]


def core_minutes(time_txt: pathlib.Path) -> float | None:
    if not time_txt.exists():
        return None
    text = time_txt.read_text()
    seconds = [float(m) for m in re.findall(r"(?:User|System) time \(seconds\): ([\d.]+)", text)]
    return sum(seconds) / 60 if seconds else None


def row(run: pathlib.Path) -> dict:
    config = yaml.safe_load((run / "config.yaml").read_text())
    records = read_jsonl(run / "metrics.jsonl")
    episodes = [r for r in records if "episode_length" in r]
    prefill = [r for r in episodes if r["step"] <= config["prefill"]]
    trained = [r for r in episodes if r["step"] > config["prefill"]]
    tail = trained[-max(1, len(trained) // 10) :] if trained else []
    mean = lambda rows, key: statistics.fmean(r[key] for r in rows) if rows else float("nan")
    last = [r for r in records if "updates" in r]
    out = {
        "run": run.name,
        "steps": records[-1]["step"] if records else 0,
        "updates": int(last[-1]["updates"]) if last else 0,
        "episodes": len(episodes),
        "core_min": core_minutes(run / "time.txt"),
        "wall_min": max((r.get("elapsed_seconds", 0) for r in records), default=0) / 60,
        "random_coverage": mean(prefill, "map_coverage"),
        "final_coverage": mean(tail, "map_coverage"),
        "final_boxes": mean(tail, "boxes_found"),
        "final_length": mean(tail, "episode_length"),
        "tail_episodes": len(tail),
        "finished": sum(r["episode_length"] < config["time_limit"] for r in tail),
    }
    entropies = [r["actor_entropy"] for r in records if "actor_entropy" in r]
    out["actor_std"] = actor_std(entropies[-1]) if entropies else None
    out["coverage_ratio"] = out["final_coverage"] / out["random_coverage"]
    diagnosis = run / "diagnosis" / "diagnosis.json"
    if diagnosis.exists():
        result = next(iter(json.loads(diagnosis.read_text()).values()))
        loop = result["open_loop"]["map"]
        out.update(
            map_open_loop=statistics.fmean(loop["model"]),
            map_repeat_last=statistics.fmean(loop["repeat_last"]),
            map_reconstruction=loop["reconstruction"],
        )
        signal = result["entropy_signal"] or {}
        out.update(
            entropy_new=signal.get("prior_entropy_new"),
            entropy_seen=signal.get("prior_entropy_seen"),
            entropy_sem=max(signal.get("prior_entropy_new_sem", 0), signal.get("prior_entropy_seen_sem", 0)),
        )
        reward = result.get("reward_signal") or {}
        out.update(reward_gap=reward.get("reward_gap"), predicted_gap=reward.get("predicted_gap"))
        actor = result.get("actor") or {}
        if "mode_mean_0" in actor:
            out["actor_mode"] = [(actor[f"mode_mean_{i}"], actor[f"saturated_{i}"]) for i in range(ACTION_DIMS)]
    return out


def fmt(value, digits=3) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def curves(root: pathlib.Path, width: int) -> None:
    """Per run, per ``width`` env steps after the prefill: mean map coverage of the training episodes
    that ended in the bin, and the actor's std (from the last ``actor_entropy`` logged in it) and,
    where the run logs it, its saturated share (the last ``actor_mode_saturated``: "sat")."""
    runs = [run for run in sorted(root.iterdir()) if (run / "metrics.jsonl").exists()]
    table = {}
    for run in runs:
        records = read_jsonl(run / "metrics.jsonl")
        prefill = yaml.safe_load((run / "config.yaml").read_text())["prefill"]
        for r in records:
            if r["step"] <= prefill:
                continue
            cell = table.setdefault((r["step"] - 1) // width, {}).setdefault(
                run.name, {"coverage": [], "std": None, "sat": None}
            )
            if "map_coverage" in r and "episode_length" in r:
                cell["coverage"].append(r["map_coverage"])
            if "actor_entropy" in r:
                cell["std"] = actor_std(r["actor_entropy"])
            if "actor_mode_saturated" in r:
                cell["sat"] = r["actor_mode_saturated"]
    print("| steps | " + " | ".join(f"{run.name} coverage (actor std)" for run in runs) + " |")
    print("| --- |" + " --- |" * len(runs))
    for b in sorted(table):
        cells = []
        for run in runs:
            c = table[b].get(run.name)
            cells.append(
                "—"
                if not c or not c["coverage"]
                else f"{statistics.fmean(c['coverage']):.3f} ({fmt(c['std'], 2)}"
                + (f", sat {c['sat']:.2f})" if c["sat"] is not None else ")")
            )
        print(f"| {b * width // 1000}-{(b + 1) * width // 1000}k | " + " | ".join(cells) + " |")


def main(root: pathlib.Path) -> None:
    rows = [row(run) for run in sorted(root.iterdir()) if (run / "metrics.jsonl").exists()]
    print(
        "| run | steps | updates | core-min | random coverage | final coverage (x random) | boxes | length "
        "| finished | actor std | map open-loop / repeat-last / recon | prior entropy new / covered (SEM) "
        "| reward gap true / predicted | actor mode fwd, strafe, turn (share saturated) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        diag = (
            f"{fmt(r.get('map_open_loop'))} / {fmt(r.get('map_repeat_last'))} / {fmt(r.get('map_reconstruction'))}"
            if "map_open_loop" in r
            else "—"
        )
        ent = (
            f"{fmt(r['entropy_new'], 4)} / {fmt(r['entropy_seen'], 4)} ({fmt(r['entropy_sem'], 2)})"
            if r.get("entropy_new") is not None
            else "—"
        )
        gap = f"{fmt(r['reward_gap'])} / {fmt(r['predicted_gap'])}" if r.get("reward_gap") is not None else "—"
        mode = ", ".join(f"{m:+.2f} ({share:.2f})" for m, share in r["actor_mode"]) if r.get("actor_mode") else "—"
        print(
            f"| {r['run']} | {r['steps']} | {r['updates']} | {fmt(r['core_min'])} | {fmt(r['random_coverage'])} "
            f"| {fmt(r['final_coverage'])} ({fmt(r['coverage_ratio'], 2)}x) | {fmt(r['final_boxes'], 2)} "
            f"| {fmt(r['final_length'])} | {r['finished']} of {r['tail_episodes']} | {fmt(r['actor_std'], 2)} "
            f"| {diag} | {ent} | {gap} | {mode} |"
        )


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", nargs="?", default=str(ROOT / "results" / "cpu" / "sizing"))
    parser.add_argument("--curves", action="store_true", help="coverage and actor std per bin of steps")
    parser.add_argument("--bin", type=int, default=5000, help="[env steps] width of a --curves bin")
    args = parser.parse_args()
    if args.curves:
        curves(pathlib.Path(args.root), args.bin)
    else:
        main(pathlib.Path(args.root))
