"""Where a training run's wall-clock time goes: env steps/s and the share of each part of the loop.

    python scripts/bench_loop.py --configs maze maze_small --steps 2000 --threads 1
    python scripts/bench_loop.py --configs maze tiny --steps 1000 --modes plan
    python scripts/bench_loop.py --configs dmc_vision cpu_bench --steps 2000 --out bench_loop.json

For each mode (``plan``: the config as given, the planner on; ``no_plan``: ``--use_plan False``)
it trains the config on a temporary logdir in two phases: first up to the end of ``prefill`` plus
``--warmup`` steps (untimed: random prefill and the pretraining burst are one-offs), then, resumed
from that checkpoint, ``--steps`` more steps, timed. The timed phase is split by wrapping the loop's
own functions (no instrumentation inside dreamer.py), each section timed *exclusively* (a section
called inside another counts only for itself):

* ``env``: the environment's ``step`` and ``reset``;
* ``observe``: encoding the observation and the posterior step (``Dreamer.observe``);
* ``actor``: the task or exploration actor when not planning (``Dreamer.act``);
* ``planning_call``: imagining, scoring and choosing the candidates (``CandidateRollout``);
* ``meta_head``: the rest of ``Planner.act`` (the meta-head's decision, the plan state, its buffer)
  and its PPO update (``Planner.maybe_train``);
* ``update``: world-model and actor-critic updates (``Dreamer.update``) and replay sampling;
* ``episodes_to_disk``, ``logging`` (scalars, videos), ``checkpoint``, ``evaluation`` (what an
  evaluation episode costs beyond the sections above);
* ``other``: the rest of the loop (bookkeeping, progress bar) and the resume.

Prints one Markdown table per config (seconds and share per section, env steps/s, the planner's
milliseconds per env step) and writes JSON to ``--out``. Threads: ``--threads`` (default 1, as the
experiment runner gives each run). Extra ``--key value`` arguments are config overrides.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import pathlib
import sys
import tempfile
import time
from collections import defaultdict

import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import checkpoints  # noqa: E402
import dreamer  # noqa: E402
import envs  # noqa: E402
import loop  # noqa: E402
import planner as planner_lib  # noqa: E402
import replay as replay_lib  # noqa: E402
import tools  # noqa: E402
import visualize  # noqa: E402
from planner import candidates  # noqa: E402

SECTIONS = (
    "env",
    "observe",
    "actor",
    "planning_call",
    "meta_head",
    "update",
    "episodes_to_disk",
    "logging",
    "checkpoint",
    "evaluation",
    "other",
)


class SectionClock:
    """Exclusive wall-clock time per section: entering a section pauses the one it is called from."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack: list[list] = []  # [name, start of its current slice]
        self.enabled = False

    @contextlib.contextmanager
    def section(self, name: str):
        if not self.enabled:
            yield
            return
        now = time.perf_counter()
        if self._stack:
            parent = self._stack[-1]
            self.seconds[parent[0]] += now - parent[1]
        self._stack.append([name, now])
        self.calls[name] += 1
        try:
            yield
        finally:
            now = time.perf_counter()
            self.seconds[name] += now - self._stack.pop()[1]
            if self._stack:
                self._stack[-1][1] = now

    def wrap(self, owner, attribute: str, name: str) -> None:
        """Replace ``owner.attribute`` (a function or method) by a timed call of it."""
        original = getattr(owner, attribute)

        @functools.wraps(original)
        def timed(*args, **kwargs):
            with self.section(name):
                return original(*args, **kwargs)

        setattr(owner, attribute, timed)


class TimedEnv:
    """An env whose ``step`` and ``reset`` count as ``env``; everything else passes through."""

    def __init__(self, env, clock: SectionClock):
        self._env, self._clock = env, clock

    def step(self, action):
        with self._clock.section("env"):
            return self._env.step(action)

    def reset(self, *args, **kwargs):
        with self._clock.section("env"):
            return self._env.reset(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._env, name)


@contextlib.contextmanager
def instrumented(clock: SectionClock):
    """Wrap the loop's functions for the duration, and put them back after."""
    targets = [
        (dreamer.Dreamer, "observe", "observe"),
        (dreamer.Dreamer, "act", "actor"),
        (candidates.CandidateRollout, "__call__", "planning_call"),
        (planner_lib.Planner, "act", "meta_head"),
        (planner_lib.Planner, "maybe_train", "meta_head"),
        (dreamer.Dreamer, "update", "update"),
        (replay_lib.Replay, "sample", "update"),
        (replay_lib, "save_episode", "episodes_to_disk"),
        (tools.Logger, "write", "logging"),
        (checkpoints, "write_checkpoint", "checkpoint"),
        (loop, "run_episodes", "evaluation"),
        (visualize, "log_run", "logging"),
    ]  # log_run: videos and images (video_every)
    for optional in ("video", "image"):
        if hasattr(tools.Logger, optional):
            targets.append((tools.Logger, optional, "logging"))
    saved = [(owner, attribute, getattr(owner, attribute)) for owner, attribute, _ in targets]
    make_env = envs.make_env
    try:
        for owner, attribute, name in targets:
            clock.wrap(owner, attribute, name)
        envs.make_env = lambda *a, **k: TimedEnv(make_env(*a, **k), clock)
        yield
    finally:
        envs.make_env = make_env
        for owner, attribute, original in saved:
            setattr(owner, attribute, original)


def measure(blocks: list[str], overrides: list[str], steps: int, warmup: int) -> dict:
    """Train to the end of prefill + warmup (untimed), then ``steps`` more, timed by section."""
    with tempfile.TemporaryDirectory(prefix="bench_loop_") as logdir:
        base = ["--logdir", logdir, "--device", "cpu", *overrides]
        config = tools.load_config(blocks, base)
        schedule = dreamer.Schedule.from_config(config)
        start = schedule.prefill + warmup
        dreamer.train(tools.load_config(blocks, [*base, "--steps", str(start * config.action_repeat)]))
        clock = SectionClock()
        with instrumented(clock):
            clock.enabled = True
            with clock.section("other"):
                began = time.perf_counter()
                counters = dreamer.train(
                    tools.load_config(blocks, [*base, "--steps", str((start + steps) * config.action_repeat)])
                )
                total = time.perf_counter() - began
            clock.enabled = False
    done = counters["step"] - start
    seconds = {name: clock.seconds.get(name, 0.0) for name in SECTIONS}
    plan_seconds = seconds["planning_call"] + seconds["meta_head"]
    return {
        "steps": done,
        "seconds": total,
        "steps_per_s": done / total,
        "sections_s": seconds,
        "share": {name: s / total for name, s in seconds.items()},
        "calls": dict(clock.calls),
        "planner_ms_per_step": 1e3 * plan_seconds / max(done, 1),
        "planning_calls": clock.calls.get("planning_call", 0),
        "planning_call_ms": 1e3 * seconds["planning_call"] / max(clock.calls.get("planning_call", 0), 1),
        "updates": counters["updates"],
    }


def markdown(results: dict[str, dict]) -> str:
    modes = list(results)
    lines = ["| section | " + " | ".join(f"{m} s | {m} share" for m in modes) + " |", "|---|" + "---|---|" * len(modes)]
    for name in SECTIONS:
        cells = [f"{results[m]['sections_s'][name]:.1f} | {100 * results[m]['share'][name]:.1f}%" for m in modes]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("| **total** | " + " | ".join(f"{results[m]['seconds']:.1f} | 100%" for m in modes) + " |")
    lines.append("| env steps/s | " + " | ".join(f"{results[m]['steps_per_s']:.2f} | " for m in modes) + " |")
    lines.append(
        "| planner ms / env step | " + " | ".join(f"{results[m]['planner_ms_per_step']:.1f} | " for m in modes) + " |"
    )
    lines.append(
        "| planning calls (ms each) | "
        + " | ".join(f"{results[m]['planning_calls']} ({results[m]['planning_call_ms']:.1f}) | " for m in modes)
        + " |"
    )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--configs", nargs="+", required=True)
    parser.add_argument("--steps", type=int, default=1000, help="timed env steps (policy steps)")
    parser.add_argument("--warmup", type=int, default=100, help="untimed steps after prefill")
    parser.add_argument("--modes", nargs="+", default=["plan", "no_plan"], choices=["plan", "no_plan"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default="bench_loop.json")
    args, overrides = parser.parse_known_args(argv)
    torch.set_num_threads(args.threads)
    try:
        tools.load_config(args.configs, overrides)  # a bad key fails here, in one line
    except tools.ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    results = {}
    for mode in args.modes:
        extra = ["--use_plan", "False"] if mode == "no_plan" else []
        print(f"timing {' '.join(args.configs)} {mode}: {args.steps} steps ...", file=sys.stderr, flush=True)
        results[mode] = measure(args.configs, [*overrides, *extra], args.steps, args.warmup)
    print(
        f"# Loop breakdown: {' '.join(args.configs + overrides)}, {args.steps} timed steps, "
        f"{args.threads} thread(s), torch {torch.__version__}\n"
    )
    print(markdown(results))
    pathlib.Path(args.out).write_text(
        json.dumps(
            {"configs": args.configs, "overrides": overrides, "threads": args.threads, "results": results}, indent=1
        )
    )
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
