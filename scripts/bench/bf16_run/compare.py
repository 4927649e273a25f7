"""fp32 against bf16 (cpu_precision 16, plan_precision 16) over one seeded maze_small run each:
the training losses at the same logged steps and the episode metrics over the last 3k steps.

    python scripts/bench/bf16_run/compare.py      # reads results/bench/bf16_run/p32 and p16
"""

import json
import pathlib
import statistics

HERE = pathlib.Path(__file__).resolve().parents[3] / "results" / "bench" / "bf16_run"
LOSSES = (
    "model_loss",
    "image_loss",
    "map_loss",
    "reward_loss",
    "kl",
    "actor_loss",
    "critic_loss",
    "actor_entropy",
    "plan_replan_rate",
    "updates_per_second",
)
EPISODE = ("map_coverage", "visited_fraction", "boxes_found", "episode_return")


def read(name):
    lines = [json.loads(line) for line in (HERE / name / "metrics.jsonl").read_text().splitlines() if line]
    train = {m["step"]: m for m in lines if "model_loss" in m}
    episodes = [m for m in lines if "map_coverage" in m and "model_loss" not in m]
    return train, episodes


def main():
    (t32, e32), (t16, e16) = read("p32"), read("p16")
    steps = sorted(set(t32) & set(t16))
    print("| step | " + " | ".join(f"{k} fp32 / bf16" for k in LOSSES if k in t32[steps[0]]) + " |")
    print("|---|" + "---|" * sum(k in t32[steps[0]] for k in LOSSES))
    for s in steps:
        cells = [f"{t32[s][k]:.4g} / {t16[s][k]:.4g}" for k in LOSSES if k in t32[s] and k in t16[s]]
        print(f"| {s} | " + " | ".join(cells) + " |")
    last = max(m["step"] for m in e32) - 3000
    print("\nepisodes after step", last)
    for k in EPISODE:
        a = [m[k] for m in e32 if m["step"] > last]
        b = [m[k] for m in e16 if m["step"] > last]
        print(f"  {k}: fp32 {statistics.fmean(a):.4g} (n={len(a)})  bf16 {statistics.fmean(b):.4g} (n={len(b)})")
    for name in ("p32", "p16"):
        done = json.loads((HERE / name / "done.json").read_text())
        print(f"  {name}: {done}")


if __name__ == "__main__":
    main()
