"""Base DreamerV3 of this library beside NM512/dreamerv3-torch, side by side: runs, curves, a gate.

    python scripts/parity.py [--root runs] [--out results/parity] [--tasks pendulum] [--seeds 3]
                             [--workers 2] [--threads 1]
    python scripts/parity.py --analyse-only --out results/parity       # redraw from the committed metrics
    python scripts/parity.py --no-train --root runs --out results/parity   # collect finished runs, redraw
    python scripts/parity.py --smoke --root /tmp/parity --out /tmp/parity_out   # the whole pipeline, tiny
    python scripts/parity.py --codes dreamerv3-torch --tasks pendulum --workers 1   # one code's runs only
    python scripts/parity.py --codes dreamer_bf16 --tasks pendulum --workers 2      # this library in bf16

The settings are experiments.yaml's ``parity`` experiment (suite ``parity``: cpu_bench sizes, base
Dreamer, the keys where this library's defaults differ from the reference's set to the reference's).
For every run of it this script

1. trains this library's run (its runner command; a finished run, with its done marker, is skipped);
2. trains the reference on the same settings through ``scripts/reference/run_ref.py`` (the
   shared keys of :data:`SHARED_KEYS` are read from this library's resolved config and passed to the
   reference, so the two cannot drift apart; skipped when its ``done.json`` exists), two runs at a
   time, each run of this library beside the reference's run of the same seed;
3. copies both codes' metrics into ``OUT/runs/parity/<task>/<code>/<seed>/`` in this library's
   ``metrics.jsonl`` form (the reference's names mapped by :data:`REFERENCE_NAMES`), so
   ``scripts/plot.py OUT/runs`` draws them too;
4. writes, per task, ``return_<task>.png`` (training return over env frames and over wall-clock
   minutes, mean +- SEM over seeds, both codes on one axis), ``losses_<task>.png`` (reward, vector
   and KL losses and the DreamerV3 world-model loss), ``curves.csv`` with every plotted number,
   ``summary.json``, and prints the gate.

The gate, per task: this library's final return (each run's mean over its last 10% of episodes,
then mean over seeds) is within 2 combined SEM of the reference's, or above it. Exit status 1 when a
task fails it, 0 when every task passes. A "code" is the reference or one of the experiment's
methods: ``dreamer`` (paired with the reference, seed by seed) and variants of it that the issue asks
to run both ways, such as ``dreamer_bf16`` (bfloat16 autocast on CPU; Pendulum only), each trained
alone and gated against the reference on its own line. ``--smoke`` runs the same pipeline on the ``parity_smoke``
settings (one seed, a tiny model, a few hundred frames: minutes); where the reference is not found it
says so and runs this library alone (no gate).
"""

from __future__ import annotations

import argparse
import calendar
import concurrent.futures
import dataclasses
import json
import math
import pathlib
import shutil
import sys
import threading
import time
import warnings
from typing import Any, Mapping, Sequence

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / "scripts", ROOT / "scripts" / "reference"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

import run_experiments  # noqa: E402
import run_ref  # noqa: E402
import tools  # noqa: E402

OURS, REFERENCE = "dreamer", "dreamerv3-torch"
REF_SCRIPT = ROOT / "scripts" / "reference" / "run_ref.py"
# Keys both codes read under the same name and meaning: the reference gets this library's values.
SHARED_KEYS = (
    "task",
    "steps",
    "action_repeat",
    "time_limit",
    "prefill",
    "train_ratio",
    "batch_size",
    "batch_length",
    "pretrain",
    "dataset_size",
    "dyn_hidden",
    "dyn_deter",
    "dyn_stoch",
    "dyn_discrete",
    "dyn_rec_depth",
    "dyn_mean_act",
    "dyn_std_act",
    "dyn_min_std",
    "units",
    "act",
    "norm",
    "model_lr",
    "opt_eps",
    "grad_clip",
    "weight_decay",
    "unimix_ratio",
    "initial",
    "kl_free",
    "dyn_scale",
    "rep_scale",
    "discount",
    "discount_lambda",
    "imag_horizon",
    "imag_gradient",
    "imag_gradient_mix",
    "reward_EMA",
    "log_every",
    "encoder.mlp_keys",
    "encoder.cnn_keys",
    "encoder.mlp_layers",
    "encoder.mlp_units",
    "encoder.symlog_inputs",
    "decoder.mlp_keys",
    "decoder.cnn_keys",
    "decoder.mlp_layers",
    "decoder.mlp_units",
    "decoder.outscale",
    "reward_head.layers",
    "reward_head.outscale",
    "cont_head.layers",
    "cont_head.outscale",
    "actor.layers",
    "actor.entropy",
    "actor.lr",
    "actor.eps",
    "actor.grad_clip",
    "actor.min_std",
    "actor.max_std",
    "actor.outscale",
    "critic.layers",
    "critic.lr",
    "critic.eps",
    "critic.grad_clip",
    "critic.outscale",
    "critic.slow_target_fraction",
    "critic.slow_target_update",
)
# The reference's metric names -> this library's (the rest keep their names).
REFERENCE_NAMES = {
    "train_return": "episode_return",
    "train_length": "episode_length",
    "value_loss": "critic_loss",
    "train_episodes": "episodes",
}
LOSSES = ("world_model_loss", "reward_loss", "kl")  # and each decoder key's loss, see loss_names
NOT_DECODER = {
    "model_loss",
    "world_model_loss",
    "reward_loss",
    "cont_loss",
    "kl_loss",
    "actor_loss",
    "critic_loss",
    "value_loss",
    "entropy_loss",
}


# --------------------------------------------------------------------------- runs
def _value(value: Any) -> str:
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    if isinstance(value, (list, tuple)):
        return ",".join(_value(v) for v in value)
    return str(value)


def reference_args(config, seed: int, logdir: pathlib.Path, threads: int) -> list[str]:
    """The reference's command line for this library's resolved ``config``."""
    args = [
        "--configs",
        "dmc_proprio",
        "--seed",
        str(seed),
        "--logdir",
        str(logdir),
        "--threads",
        str(threads),
        # no evaluation episodes (this library's parity runs have none); its loop trains in chunks of
        # eval_every frames and checks `steps` between them: one chunk per log keeps the overshoot small
        "--eval_episode_num",
        "0",
        "--eval_every",
        _value(config.log_every),
        "--video_pred_log",
        "False",
    ]
    for key in SHARED_KEYS:
        value = config
        for part in key.split("."):
            value = value[part]
        args += [f"--{key}", _value(value)]
    return args


def reference_done(logdir: pathlib.Path) -> bool:
    return (logdir / "done.json").exists()


def collected(out: pathlib.Path, run: run_experiments.Run, code: str) -> bool:
    """Whether ``out`` already holds this code's finished run of this seed (committed results, laid
    out as the runner's ``--collected`` reads them)."""
    return (run_experiments.collected_dir(dataclasses.replace(run, method=code), out / "runs") / "done.json").exists()


_PROBE_LOCK = threading.Lock()  # pairs run in threads; the thread count below is the process's


def record_machine(logdir: pathlib.Path, threads: int) -> None:
    """Append the machine record (``tools.append_machine_record``) that this library's runs write at
    each start to a reference run's logdir, measured here at the run's thread count just before its
    launch (the reference's code stays as published). The two codes' rates are not measured at the
    same moment (this library's after building its agent, beside the reference's start), so they
    describe the machine, not a comparison; the boot and the time are what :func:`side_by_side_ratio`
    reads."""
    import torch

    logdir.mkdir(parents=True, exist_ok=True)
    with _PROBE_LOCK:
        previous = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            tools.append_machine_record(logdir, torch.device("cpu"), measured_by="parity.py, before the launch")
        finally:
            torch.set_num_threads(previous)


def run_pair(
    ours: run_experiments.Run,
    config,
    threads: int,
    ref_dir: pathlib.Path | None,
    out: pathlib.Path,
    codes: Sequence[str] = (OURS, REFERENCE),
) -> list[tuple[str, int]]:
    """Train one seed of this library's ``ours.method`` and, where that is :data:`OURS`, the
    reference's run of the same seed, at the same time (two processes), each only if it is in
    ``codes``; a run finished in ROOT or already collected in OUT is skipped."""
    env = run_experiments.thread_env(threads)
    jobs = []
    code = ours.method
    if code in codes and not (run_experiments.is_finished(ours) or collected(out, ours, code)):
        jobs.append((code, ours.command(), ours.log_path, None))
    ref_log = ours.logdir.parent.parent / REFERENCE / str(ours.seed)
    if (
        code == OURS
        and REFERENCE in codes
        and ref_dir is not None
        and not (reference_done(ref_log) or collected(out, ours, REFERENCE))
    ):
        command = [sys.executable, str(REF_SCRIPT), *reference_args(config, ours.seed, ref_log, threads)]
        jobs.append((REFERENCE, command, ref_log / "train.log", ref_log))

    if any(job[0] == REFERENCE for job in jobs):  # its machine, as this library's runs record their own
        record_machine(ref_log, threads)

    def go(job):
        name, command, log_path, done_dir = job
        log_path.parent.mkdir(parents=True, exist_ok=True)
        # a reference run that resumes from its own latest.pt: its earlier starts' training time counts
        earlier = run_ref.resumed_seconds(done_dir) if done_dir is not None else 0.0
        code, seconds = run_experiments.launch_timed(command, str(ROOT), str(log_path), env)
        seconds += earlier
        if done_dir is not None and code == 0:
            tools.atomic_write_bytes(done_dir / "done.json", json.dumps({"wall_s": seconds}).encode())
        print(f"{ours.task}/{name}/{ours.seed}: exit {code} after {seconds / 60:.1f} min", flush=True)
        return name, code

    with concurrent.futures.ThreadPoolExecutor(max(1, len(jobs))) as pool:
        return list(pool.map(go, jobs))


# --------------------------------------------------------------------------- metrics
def read_jsonl(path: pathlib.Path) -> list[dict]:
    import plot

    return plot.read_metrics(path) if path.exists() else []


def convert_reference(records: Sequence[Mapping[str, Any]], action_repeat: int) -> list[dict]:
    """The reference's metrics.jsonl lines in this library's names; its world-model loss is already
    the DreamerV3 sum (``world_model_loss``). Its prefill episodes are all logged at step 0 (its
    logger's step moves only after prefill); they get the frames they ended at, ``dataset_size``
    (steps stored so far) x ``action_repeat``, as every later episode line has."""
    out = []
    for record in records:
        line = {REFERENCE_NAMES.get(k, k): v for k, v in record.items()}
        if line["step"] == 0 and "episode_return" in line and "dataset_size" in line:
            line["step"] = int(line["dataset_size"]) * int(action_repeat)
        if "model_loss" in line:
            line["world_model_loss"] = line["model_loss"]
        out.append(line)
    return out


def with_world_model_loss(records: Sequence[Mapping[str, Any]]) -> list[dict]:
    """This library's lines with ``world_model_loss`` = model_loss without the entropy head's loss
    (the head is this library's addition, trained on a detached h; the reference has none)."""
    out = []
    for record in records:
        line = dict(record)
        if "model_loss" in line:
            line["world_model_loss"] = line["model_loss"] - line.get("entropy_loss", 0.0)
        out.append(line)
    return out


def collect(root: pathlib.Path, out: pathlib.Path, runs: Sequence[run_experiments.Run]) -> None:
    """Every code's files under ``out/runs`` (metrics.jsonl, config, done marker); the reference's
    with the runs of :data:`OURS`."""
    for run in runs:
        ref_log = run.logdir.parent.parent / REFERENCE / str(run.seed)
        sources = [(run.method, run.logdir)] + ([(REFERENCE, ref_log)] if run.method == OURS else [])
        for code, source in sources:
            metrics = source / "metrics.jsonl"
            if not metrics.exists():
                continue
            target = out / "runs" / "parity" / run.task / code / str(run.seed)
            target.mkdir(parents=True, exist_ok=True)
            records = read_jsonl(metrics)
            repeat = run_experiments._resolve(run.configs, run.overrides).action_repeat
            records = convert_reference(records, repeat) if code == REFERENCE else with_world_model_loss(records)
            tools.atomic_write_bytes(target / "metrics.jsonl", "".join(json.dumps(r) + "\n" for r in records).encode())
            for name in ("config.yaml", "done.json", tools.MACHINE_RECORD):
                if (source / name).exists():
                    shutil.copyfile(source / name, target / name)
            if code == REFERENCE:
                tools.atomic_write_bytes(
                    target / "command.json",
                    json.dumps(
                        reference_args(run_experiments._resolve(run.configs, run.overrides), run.seed, ref_log, 1)
                    ).encode(),
                )


def episodes(records: Sequence[Mapping[str, Any]], frames: float) -> tuple[np.ndarray, np.ndarray]:
    """(frames [E], return [E]) of the episodes that ended by ``frames`` (the reference runs past)."""
    rows = [(r["step"], r["episode_return"]) for r in records if "episode_return" in r and r["step"] <= frames]
    return (np.array([s for s, _ in rows], float), np.array([v for _, v in rows], float))


def wall_clock(records: Sequence[Mapping[str, Any]], frames: np.ndarray) -> np.ndarray:
    """Seconds of training at each of ``frames``, interpolated from the logged ``elapsed_seconds``."""
    pairs = [(r["step"], r["elapsed_seconds"]) for r in records if "elapsed_seconds" in r]
    if not pairs:
        return np.full(len(frames), np.nan)
    steps, seconds = (np.array(v, float) for v in zip(*pairs))
    return np.interp(frames, np.concatenate([[0.0], steps]), np.concatenate([[0.0], seconds]))


def final_return(returns: np.ndarray, fraction: float = 0.1) -> float:
    """The mean over a run's last ``fraction`` of episodes (at least one)."""
    count = max(1, int(math.ceil(fraction * len(returns))))
    return float(np.mean(returns[-count:]))


def initial_return(returns: np.ndarray, fraction: float = 0.1) -> float:
    """The mean over a run's first ``fraction`` of episodes (at least one): on the parity settings
    mostly the prefill's random policy, the level a run that learns nothing stays at."""
    count = max(1, int(math.ceil(fraction * len(returns))))
    return float(np.mean(returns[:count]))


def sem(values: Sequence[float]) -> float:
    """plot.sem of one seed's value per run; 0 (no spread known) for a single seed."""
    import plot

    return float(plot.sem(np.asarray(values, float))) if len(values) > 1 else 0.0


def gate(ours: Sequence[float], reference: Sequence[float], k: float = 2.0) -> dict[str, Any]:
    """This library's final returns against the reference's -> the figures and ``passed``: within
    ``k`` combined SEM (sqrt(SEM_o^2 + SEM_r^2)) of the reference's mean, or above it."""
    mean_o, mean_r = float(np.mean(ours)), float(np.mean(reference))
    combined = math.sqrt(sem(ours) ** 2 + sem(reference) ** 2)
    difference = mean_o - mean_r
    in_sem = difference / combined if combined > 0 else None  # None: one seed each, no SEM
    return {
        "ours_mean": mean_o,
        "ours_sem": sem(ours),
        "reference_mean": mean_r,
        "reference_sem": sem(reference),
        "difference": difference,
        "combined_sem": combined,
        "difference_in_sem": in_sem,
        "passed": bool(difference >= -k * combined),
        "seeds": [len(ours), len(reference)],
    }


def run_time(records: Sequence[Mapping[str, Any]], frames: float) -> float | None:
    """Training seconds to reach ``frames`` (the first logged elapsed at or past it; the last one before)."""
    pairs = [(r["step"], r["elapsed_seconds"]) for r in records if "elapsed_seconds" in r]
    if not pairs:
        return None
    past = [seconds for step, seconds in pairs if step >= frames]
    return float(past[0] if past else pairs[-1][1])


def machines(out: pathlib.Path, task: str, code: str, seed: int) -> list[dict]:
    """A collected run's machine records, one per start, cut to what tells VMs apart."""
    keep = ("boot_id", "cpu", "isa", "threads", "matmul_gflops", "copy_gbs", "time")
    return [
        {k: r.get(k) for k in keep}
        for r in tools.read_machine_records(out / "runs" / "parity" / task / code / str(seed))
    ]


# Two runs ran side by side when their only starts were on one VM boot within this many seconds.
SIDE_BY_SIDE_S = 600.0


def _started(record: Mapping[str, Any]) -> float | None:
    try:
        return calendar.timegm(time.strptime(record["time"], "%Y-%m-%dT%H:%M:%SZ"))
    except (KeyError, TypeError, ValueError):
        return None


def side_by_side_ratio(ours: Mapping[str, Any], reference: Mapping[str, Any]) -> dict[str, Any]:
    """Wall time per frame, this library / the reference, over the seeds whose two runs ran side by
    side: each in one start, on the same VM boot (the machine records' ``boot_id``), started within
    :data:`SIDE_BY_SIDE_S` of each other. That is the like-for-like figure: the pooled ratio mixes VMs
    up to 4x apart, and one boot alone can hold a run beside an idle core and one beside a busy one.
    ``None`` with no such seed (runs from before the records)."""
    seeds = []
    for seed, records in ours["machines"].items():
        theirs = reference["machines"].get(seed, [])
        if not (len(records) == len(theirs) == 1 and ours["seconds"].get(seed) and reference["seconds"].get(seed)):
            continue
        a, b = records[0], theirs[0]
        times = _started(a), _started(b)
        if (
            a.get("boot_id")
            and a.get("boot_id") == b.get("boot_id")
            and None not in times
            and abs(times[0] - times[1]) <= SIDE_BY_SIDE_S
        ):
            seeds.append(seed)
    seeds.sort()
    ratio = (
        float(np.mean([ours["seconds"][s] for s in seeds]) / np.mean([reference["seconds"][s] for s in seeds]))
        if seeds
        else None
    )
    return {"side_by_side_wall_time_ratio": ratio, "side_by_side_seeds": seeds}


# --------------------------------------------------------------------------- analysis
def code_order(codes) -> list[str]:
    """:data:`OURS` first, its variants by name, the reference last."""
    return sorted(codes, key=lambda c: (c != OURS, c == REFERENCE, c))


def load_task(out: pathlib.Path, task: str) -> dict[str, dict[int, list[dict]]]:
    """``{code: {seed: records}}`` of every code collected for ``task`` (in :func:`code_order`)."""
    base = out / "runs" / "parity" / task
    found: dict[str, dict[int, list[dict]]] = {}
    codes = [d.name for d in base.iterdir() if d.is_dir()] if base.exists() else []
    for code in code_order(codes):
        for seed_dir in sorted((base / code).glob("*")):
            records = read_jsonl(seed_dir / "metrics.jsonl")
            if records:
                found.setdefault(code, {})[int(seed_dir.name)] = records
    return found


def binned(x: np.ndarray, y: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Mean of ``y`` in each bin of ``x`` (NaN where empty)."""
    index = np.digitize(x, edges) - 1
    return np.array([y[index == i].mean() if (index == i).any() else np.nan for i in range(len(edges) - 1)])


def loss_names(data: Mapping[str, Mapping[int, Sequence[Mapping[str, Any]]]]) -> list[str]:
    """The losses drawn side by side: :data:`LOSSES` with, before ``kl``, the decoder's per-key losses
    (``<key>_loss``: Pendulum's ``vector_loss``, walker's ``height_loss``, ...) that every code logs."""
    logged = [
        {k for records in runs.values() for r in records for k in r if k.endswith("_loss")} for runs in data.values()
    ]
    common = set.intersection(*logged) - NOT_DECODER if logged else set()
    return [*LOSSES[:-1], *sorted(common), LOSSES[-1]]


def analyse(out: pathlib.Path, tasks: Mapping[str, float], bins: int = 20) -> tuple[dict, list[dict]]:
    """Per task: final returns, the gate, wall time per frame, and the curves' numbers (CSV rows)."""
    summary, rows = {}, []
    for task, frames in tasks.items():
        data = load_task(out, task)
        task_summary: dict[str, Any] = {"frames": frames}
        for code, runs in data.items():
            finals, initials, seconds = {}, {}, {}
            for seed, records in runs.items():
                steps, returns = episodes(records, frames)
                if len(returns):
                    finals[seed], initials[seed] = final_return(returns), initial_return(returns)
                seconds[seed] = run_time(records, frames)
            task_summary[code] = {
                "final_return": finals,
                "initial_return": initials,
                "seconds": seconds,
                "seconds_per_frame": float(np.mean([s / frames for s in seconds.values() if s]))
                if any(seconds.values())
                else None,
                "machines": {seed: machines(out, task, code, seed) for seed in runs},
            }
        reference = task_summary.get(REFERENCE, {})
        for code in data:
            if code == REFERENCE or not (task_summary[code]["final_return"] and reference.get("final_return")):
                continue
            o, r = task_summary[code]["seconds_per_frame"], reference["seconds_per_frame"]
            task_summary.setdefault("gates", {})[code] = dict(
                gate(list(task_summary[code]["final_return"].values()), list(reference["final_return"].values())),
                wall_time_ratio=o / r if o and r else None,
                **side_by_side_ratio(task_summary[code], reference),
            )
        if OURS in task_summary.get("gates", {}):  # base DreamerV3's gate under its own keys, as before variants
            task_summary["gate"] = task_summary["gates"][OURS]
            task_summary["wall_time_ratio"] = task_summary["gates"][OURS]["wall_time_ratio"]
        summary[task] = task_summary
        # curves: returns and losses in frame bins; returns in wall-clock bins
        edges = np.linspace(0.0, frames, bins + 1)
        longest = max((run_time(rec, frames) or 0.0 for runs in data.values() for rec in runs.values()), default=0.0)
        time_edges = np.linspace(0.0, max(longest, 1.0) / 60.0, bins + 1)
        losses = loss_names(data)
        for code, runs in data.items():
            curves = {}
            for seed, records in runs.items():
                steps, returns = episodes(records, frames)
                curves.setdefault(("episode_return", "frames"), []).append(binned(steps, returns, edges))
                minutes = wall_clock(records, steps) / 60.0
                curves.setdefault(("episode_return", "minutes"), []).append(binned(minutes, returns, time_edges))
                for loss in losses:
                    points = [(r["step"], r[loss]) for r in records if loss in r and r["step"] <= frames]
                    if points:
                        x, y = (np.array(v, float) for v in zip(*points))
                        curves.setdefault((loss, "frames"), []).append(binned(x, y, edges))
            for (metric, axis), per_seed in curves.items():
                matrix = np.array(per_seed)
                grid = edges if axis == "frames" else time_edges
                centres = (grid[:-1] + grid[1:]) / 2
                with warnings.catch_warnings():  # all-NaN bins (no episode ended there) stay NaN
                    warnings.simplefilter("ignore", RuntimeWarning)
                    mean = np.nanmean(matrix, axis=0)
                    count = np.sum(~np.isnan(matrix), axis=0)
                    spread = np.nanstd(matrix, axis=0, ddof=1) / np.sqrt(np.maximum(count, 1))
                for i, x in enumerate(centres):
                    if count[i]:
                        rows.append(
                            {
                                "task": task,
                                "code": code,
                                "metric": metric,
                                "axis": axis,
                                "x": float(x),
                                "mean": float(mean[i]),
                                "sem": float(spread[i]) if count[i] > 1 else 0.0,
                                "seeds": int(count[i]),
                            }
                        )
    return summary, rows


def draw(out: pathlib.Path, rows: Sequence[Mapping[str, Any]]) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {OURS: "tab:blue", REFERENCE: "tab:orange", "dreamer_bf16": "tab:green"}
    labels = {
        OURS: "this library (no_plan)",
        REFERENCE: "dreamerv3-torch",
        "dreamer_bf16": "this library, bf16 autocast (cpu_precision 16)",
    }
    spare = iter(["tab:purple", "tab:brown", "tab:pink", "tab:olive"])
    written = []
    for task in dict.fromkeys(r["task"] for r in rows):
        for name, panels in (
            (f"return_{task}", [("episode_return", "frames"), ("episode_return", "minutes")]),
            (
                f"losses_{task}",
                [
                    (loss, "frames")
                    for loss in dict.fromkeys(
                        r["metric"] for r in rows if r["task"] == task and r["metric"] != "episode_return"
                    )
                ],
            ),
        ):
            if not panels:  # no loss logged by any code of this task
                continue
            fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.4), squeeze=False)
            for ax, (metric, axis) in zip(axes[0], panels):
                for code in code_order({r["code"] for r in rows if r["task"] == task}):
                    sel = [
                        r
                        for r in rows
                        if r["task"] == task and r["code"] == code and r["metric"] == metric and r["axis"] == axis
                    ]
                    if not sel:
                        continue
                    if code not in colors:
                        colors[code], labels[code] = next(spare, "tab:gray"), f"this library ({code})"
                    x = np.array([r["x"] for r in sel])
                    mean, err = np.array([r["mean"] for r in sel]), np.array([r["sem"] for r in sel])
                    seeds = max(r["seeds"] for r in sel)
                    ax.plot(x, mean, color=colors[code], label=f"{labels[code]} ({seeds} seeds)")
                    ax.fill_between(x, mean - err, mean + err, color=colors[code], alpha=0.25, linewidth=0)
                ax.set_xlabel("env frames" if axis == "frames" else "wall-clock minutes (one thread)")
                ax.set_ylabel(metric)
                ax.set_title(f"{task}: {metric}", fontsize=9)
                ax.grid(alpha=0.3)
            if axes[0][0].get_legend_handles_labels()[0]:  # a task with no losses logged has no curve there
                axes[0][0].legend(fontsize=7)
            fig.tight_layout()
            path = out / f"{name}.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            written.append(path)
    return written


def write_outputs(out: pathlib.Path, summary: Mapping[str, Any], rows: Sequence[Mapping[str, Any]]) -> None:
    import csv

    out.mkdir(parents=True, exist_ok=True)
    tools.atomic_write_bytes(out / "summary.json", json.dumps(summary, indent=1).encode())
    with open(out / "curves.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, ["task", "code", "metric", "axis", "x", "mean", "sem", "seeds"])
        writer.writeheader()
        writer.writerows(rows)
    draw(out, rows)


def side_by_side_text(g: Mapping[str, Any]) -> str:
    seeds, ratio = g.get("side_by_side_seeds") or [], g.get("side_by_side_wall_time_ratio")
    if ratio is None:
        return "n/a side by side (no seed whose two runs' machine records show one VM boot, started together)"
    return f"{ratio:.2f}x side by side (seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))})"


def report(summary: Mapping[str, Any], status_of: Sequence[str] | None = None) -> tuple[str, int]:
    """The gate's lines, one per task and code of this library, and the exit status: 1 when any
    gated code of any task in ``status_of`` (default: every task) fails."""
    lines, status = ["parity gate: this library's final return within 2 combined SEM of dreamerv3-torch's, or above"], 0
    for task, s in summary.items():
        if not s.get("gates"):
            codes = [
                c
                for c in code_order(k for k in s if isinstance(s[k], dict) and "final_return" in s[k])
                if s[c]["final_return"]
            ]
            lines.append(f"  {task}: no gate (finished episodes from {', '.join(codes) or 'neither code'} only)")
            for code in codes:  # did it learn at all? (the DMC task was chosen by this, results/parity)
                first, last = (list(s[code][key].values()) for key in ("initial_return", "final_return"))
                lines.append(
                    f"    {code}: first 10% of episodes {np.mean(first):.1f} -> last 10% {np.mean(last):.1f}"
                    f" ({len(last)} seed{'s' if len(last) > 1 else ''})"
                )
            continue
        for code, g in s["gates"].items():
            ratio = g.get("wall_time_ratio")
            name = "this library" if code == OURS else f"this library ({code})"
            lines.append(
                f"  {task}: {'PASS' if g['passed'] else 'FAIL'}  {name} {g['ours_mean']:.1f} +- "
                f"{g['ours_sem']:.1f} ({g['seeds'][0]} seeds), dreamerv3-torch {g['reference_mean']:.1f} +- "
                f"{g['reference_sem']:.1f} ({g['seeds'][1]} seeds): difference {g['difference']:+.1f} = "
                f"{'n/a (no SEM from one seed)' if g['difference_in_sem'] is None else format(g['difference_in_sem'], '+.2f')}"
                f" combined SEM; wall time per frame "
                f"{'n/a' if ratio is None else f'{ratio:.2f}x'} the reference's over all seeds, "
                f"{side_by_side_text(g)}"
            )
            if status_of is None or task in status_of:
                status = max(status, 0 if g["passed"] else 1)
    return "\n".join(lines), status


# --------------------------------------------------------------------------- main
def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", default="runs", help="where the runs train (ROOT/parity/<task>/<code>/<seed>)")
    parser.add_argument("--out", default="results/parity", help="metrics copies, figures, CSV, summary")
    parser.add_argument("--tasks", nargs="+", default=None, help="only these tasks of the experiment")
    parser.add_argument("--seeds", type=int, default=None, help="only the first K seeds")
    parser.add_argument("--workers", type=int, default=2, help="runs at a time (a pair: both codes, one seed)")
    parser.add_argument("--threads", type=int, default=1, help="threads per run")
    parser.add_argument(
        "--codes",
        nargs="+",
        default=None,
        help="train only these codes: the experiment's methods (dreamer, dreamer_bf16) and "
        "dreamerv3-torch (e.g. the reference's seed alone on a core of its own when the "
        "other core is busy); the analysis still reads every code",
    )
    parser.add_argument("--smoke", action="store_true", help="the parity_smoke experiment: the pipeline in minutes")
    parser.add_argument("--no-train", action="store_true", help="train nothing: collect ROOT's runs into OUT, redraw")
    parser.add_argument("--analyse-only", action="store_true", help="train and collect nothing: redraw from OUT/runs")
    parser.add_argument("--experiments", default=str(run_experiments.EXPERIMENTS_PATH))
    return parser.parse_args(argv)


def analysed_tasks(
    spec, experiment: str, root: pathlib.Path, chosen: Mapping[str, float], out: pathlib.Path
) -> dict[str, float]:
    """``{task: frames}`` to analyse: the ``--tasks`` chosen, and every other task of the experiment
    that OUT already holds runs of, in the experiment's order. summary.json and curves.csv are
    rewritten whole, so training or collecting one task must not drop the others from them."""
    every = {r.task: r for r in run_experiments.expand(spec, experiment, root)}
    return {
        task: chosen[task] if task in chosen else float(run_experiments._resolve(r.configs, r.overrides).steps)
        for task, r in every.items()
        if task in chosen or (out / "runs" / "parity" / task).is_dir()
    }


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    spec = run_experiments.load_experiments(pathlib.Path(args.experiments))
    experiment = "parity_smoke" if args.smoke else "parity"
    root, out = pathlib.Path(args.root).expanduser().resolve(), pathlib.Path(args.out)
    runs = run_experiments.expand(spec, experiment, root, seeds=args.seeds, tasks=args.tasks)
    # The runs of both codes live under one name, whatever the experiment is called.
    runs = [
        dataclasses.replace(r, experiment="parity", logdir=root / "parity" / r.task / r.method / str(r.seed))
        for r in runs
    ]
    configs = {r.name: run_experiments._resolve(r.configs, r.overrides) for r in runs}
    tasks = {r.task: float(configs[r.name].steps) for r in runs}
    known = code_order({r.method for r in runs} | {REFERENCE})
    codes = known if args.codes is None else args.codes
    unknown = [c for c in codes if c not in known]
    if unknown:
        print(
            f"error: unknown code(s) {', '.join(unknown)}; the {experiment} experiment has {', '.join(known)}",
            file=sys.stderr,
        )
        return 2
    if not (args.analyse_only or args.no_train):
        ref_dir = run_ref.reference_dir()
        if ref_dir is None:
            print(f"dreamerv3-torch not found ({run_ref.MISSING}): running this library alone, no gate", flush=True)
        pair = ref_dir is not None and OURS in codes and REFERENCE in codes
        workers = max(1, args.workers // 2) if pair else max(1, args.workers)
        with concurrent.futures.ThreadPoolExecutor(workers) as pool:
            results = list(pool.map(lambda r: run_pair(r, configs[r.name], args.threads, ref_dir, out, codes), runs))
        failed = [name for pair in results for name, code in pair if code != 0]
        if failed:
            print(f"error: {len(failed)} run(s) failed ({', '.join(failed)}); see their train.log", file=sys.stderr)
            return 1
    if not args.analyse_only:
        collect(root, out, runs)
    summary, rows = analyse(out, analysed_tasks(spec, experiment, root, tasks, out))
    write_outputs(out, summary, rows)
    text, status = report(summary, status_of=list(tasks))  # the tasks asked for; the others are printed
    print(text)
    print(f"wrote {out}/summary.json, curves.csv, return_<task>.png, losses_<task>.png")
    return status


if __name__ == "__main__":
    sys.exit(main())
