"""The paper's figures and final-value table, drawn from the ``metrics.jsonl`` of finished runs.

    python scripts/plot.py ROOT [ROOT ...] --out DIR [--sem 2] [--iqm] [--window 0.1]
                           [--points 200] [--reps 2000] [--metric NAME ...] [--common_steps]

Inputs. Run directories laid out as ``<root>/<experiment>/<task>/<method>/<seed>/metrics.jsonl``
(one JSON object per line, each with ``step`` = environment frames). Every metrics.jsonl below each
ROOT is read. The labels are the run directory's last four path levels, counted below ROOT where
it is deep enough and continued above it otherwise, so ROOT may be the top, one experiment, one
task, one method or one run. Deeper nesting joins the extra levels into the experiment name.
A run that was resumed appends to its metrics.jsonl: where ``step`` goes backwards, the lines the
crashed run wrote from that step on are dropped (TensorBoard does the same with ``purge_step``).
The ``config.yaml`` beside a metrics.jsonl is read for two things only: the suite (from its
``task`` when the task directory's name does not start with ``dmc``, ``crafter`` or ``maze``)
and a maze run's porosity.

Maze porosity: a task directory named ``maze_p<float>`` (the experiment runner's names, e.g.
``maze_p0.4``) gives the porosity; otherwise ``maze: porosity:`` of the run's config.yaml; a maze
run with neither is left out of the porosity figure.

Statistics (the paper's Experiments section). Each seed's curve is smoothed by a trailing rolling
mean over 10% of its step span (``--window``), resampled by linear interpolation onto a grid of
``--points`` steps shared by the method's seeds (the overlap of their step ranges, so a curve ends
where the method's shortest seed ends), then aggregated across seeds as the mean with a band of
+-``--sem`` standard errors (1 by default; the paper's DMC figures use 2), or, with ``--iqm``, as
the interquartile mean with a 95% stratified-bootstrap confidence interval from ``rliable``. A
final value is a seed's mean over the last 10% of its step span; the table gives their mean +-
1 SEM across seeds and, when rliable is importable, their IQM [95% CI]. With ``--common_steps``
every run's final window ends at the step the task's shortest run reached (for runs that a
``time_budget`` stopped at different steps); the table's CSV says where in ``until_step``.

Figures (PNG, each with a CSV of every plotted number: experiment, task, method, metric, seed
(or ``aggregate``), stat, band, x, y, low, high, n_seeds):

* ``curves_<exp>``: per experiment, one panel per task, the suite's main metric (maze: episode
  length, lower is better; DMC, Crafter and others: episode return); six DMC tasks make the
  paper's 2x3 grid, the maze porosities its per-porosity curves;
* ``eval_<exp>``: the same for ``eval_return`` (the paper reports training curves only);
* ``maze_porosity_<exp>``: final episode length per method vs porosity (mean +-k SEM, seeds dotted);
* ``crafter_<exp>``: return and ``crafter_score`` per Crafter task;
  ``crafter_success_rates_<exp>_<task>`` and ``crafter_achievement_counts_<exp>_<task>``: one panel
  per achievement (``success_rate_<name>``, ``log_achievement_<name>``);
* ``ablations``: one panel per (experiment, task) of every ablation or sweep experiment (see
  ``is_ablation``), main metric;
* ``replan_prob_<exp>`` and ``plan_length_<exp>``: the Planner Metrics appendix. Per task and
  method: solid, the seeds' mean of ``<prefix>_mean``; band, +- the seeds' mean of ``<prefix>_std``
  (a per-episode standard deviation, not an error bar; omitted when the std is not logged);
  dotted, the seeds' mean of ``<prefix>_max``. Each is smoothed per seed like the curves;
* ``curves_<exp>_<metric>`` for each ``--metric``;
* ``final_table.md`` / ``final_table.csv``: final values per experiment, task, metric and method.

Missing metrics skip a figure; the script prints every figure written and every one skipped, with
why. A ROOT that does not exist or holds no metrics.jsonl is a one-line error, exit status 2.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import pathlib
import re
import sys
from typing import Callable, Iterable, Sequence

import numpy as np

try:  # the pure functions below work without matplotlib; main() says how to install it
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
except ImportError:  # pragma: no cover - exercised only without the `plot` extra
    plt = None

INSTALL_HINT = "pip install 'enter-the-void[plot]' (matplotlib, rliable)"

SUITES = ("dmc", "crafter", "maze")
MAIN_METRIC = {"maze": "episode_length", "dmc": "episode_return", "crafter": "episode_return"}
TABLE_METRICS = {"crafter": ("crafter_score",), "maze": ("success",)}  # besides the main metric
DMC_ORDER = ("walker_walk", "reacher_hard", "cheetah_run", "cartpole_swingup", "acrobot_swingup", "hopper_hop")
# Ablations and sweeps (experiments.yaml: ablate_mpc, ablate_meta_reward, sweep_choices, ...): an
# experiment name with one of these, or a method name matching ABLATION_METHOD (configs.yaml's
# ablation blocks, experiments.yaml's plan_N<count> / plan_L<seq_length>).
ABLATION_EXPERIMENTS = ("ablat", "sweep", "sensitiv")
ABLATION_METHOD = re.compile(r"mpc|meta_(entropy|reward|mix)|score_(reward|entropy)|plan_[NL]\d+$")
MAZE_TASK = re.compile(r"^maze_p(\d+(?:\.\d*)?|\.\d+)$")
CSV_COLUMNS = ("experiment", "task", "method", "metric", "seed", "stat", "band", "x", "y", "low", "high", "n_seeds")


class UsageError(Exception):
    """A problem with the command line's inputs; main() prints it on one line and exits 2."""


class Skip(Exception):
    """A figure these runs cannot draw; the message says why."""


# ============================================================================ pure math


def rolling_mean(steps: np.ndarray, values: np.ndarray, window: float) -> np.ndarray:
    """Trailing rolling mean over a window measured in steps.

    steps: [T], ascending; values: [T]; window >= 0 (in the units of ``steps``) -> [T] where
    out[i] = mean(values[j] for steps[i] - window <= steps[j] <= steps[i]). The first points
    average over the shorter history they have (no padding).
    """
    steps, values = np.asarray(steps, float), np.asarray(values, float)
    cumsum = np.concatenate([[0.0], np.cumsum(values)])
    lo = np.searchsorted(steps, steps - window, side="left")
    hi = np.searchsorted(steps, steps, side="right")
    return (cumsum[hi] - cumsum[lo]) / (hi - lo)


def sem(values: np.ndarray, axis: int = 0) -> np.ndarray:
    """Standard error of the mean, std (ddof=1) / sqrt(n), along ``axis``.

    values: [S, ...] with S seeds on ``axis`` -> the shape without ``axis``; NaN where S < 2.
    """
    values = np.asarray(values, float)
    n = values.shape[axis]
    if n < 2:
        return np.full(np.delete(values.shape, axis), np.nan) if values.ndim > 1 else np.float64(np.nan)
    return values.std(axis=axis, ddof=1) / math.sqrt(n)


def common_grid(step_arrays: Sequence[np.ndarray], points: int) -> np.ndarray:
    """Evenly spaced steps covered by every seed: the overlap of their ranges.

    step_arrays: S arrays [T_s], each ascending -> [points] from max of the first steps to min of
    the last steps; [1] when the overlap is one step; [0] (empty) when the ranges do not overlap.
    """
    start = max(float(steps[0]) for steps in step_arrays)
    end = min(float(steps[-1]) for steps in step_arrays)
    if start > end:
        return np.zeros(0)
    return np.array([start]) if start == end else np.linspace(start, end, points)


def resample(steps: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Linear interpolation of one seed's curve onto ``grid``.

    steps: [T], ascending; values: [T]; grid: [G] -> [G], NaN outside [steps[0], steps[-1]].
    """
    out = np.interp(grid, steps, values)
    out[(grid < steps[0]) | (grid > steps[-1])] = np.nan
    return out


def final_window_value(steps: np.ndarray, values: np.ndarray, fraction: float = 0.1) -> float:
    """Mean of a run's values over the last ``fraction`` of its step span.

    steps: [T], ascending; values: [T] -> mean(values[steps >= steps[-1] - fraction * (steps[-1] -
    steps[0])]), the same number the rolling mean of that window gives at the last point.
    """
    steps, values = np.asarray(steps, float), np.asarray(values, float)
    threshold = steps[-1] - fraction * (steps[-1] - steps[0])
    return float(values[steps >= threshold].mean())


def iqm(scores: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """Interquartile mean: the mean of the middle values after cutting int(0.25 n) from each end
    (``scipy.stats.trim_mean(scores, 0.25)``, what ``rliable.metrics.aggregate_iqm`` computes).

    scores: any shape; axis=None -> a float over all entries; axis=k -> the shape without axis k.
    """
    scores = np.asarray(scores, float)
    if axis is None:
        scores, axis = scores.ravel(), 0
    ordered = np.sort(scores, axis=axis)
    n = ordered.shape[axis]
    cut = int(0.25 * n)
    middle = np.take(ordered, np.arange(cut, n - cut), axis=axis).mean(axis=axis)
    return float(middle) if np.ndim(middle) == 0 else middle


# ============================================================================ rliable


def rliable_library():
    """rliable's ``library`` module, or None where it is not importable. (Import errors other than
    ImportError happen: rliable 1.2 pins arch<8, and arch 7 fails to import under pandas 3.)"""
    try:
        from rliable import library
    except Exception:  # noqa: BLE001 - any failure means "no rliable"; the caller says so
        return None
    return library


def iqm_interval(scores: np.ndarray, reps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """IQM across runs and its 95% stratified-bootstrap percentile interval, via rliable.

    scores: [S, G] (S seeds; G strata, e.g. grid points, each resampled on its own) ->
    (iqm [G], low [G], high [G]); None where rliable is not importable. rliable draws its
    bootstrap indices from NumPy's global generator, so it is seeded here and restored after.
    """
    library = rliable_library()
    if library is None:
        return None
    data = np.asarray(scores, float)[:, None, :]  # rliable's layout: [runs, tasks, ...]
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        point, interval = library.get_interval_estimates({"x": data}, lambda s: iqm(s[:, 0, :], axis=0), reps=reps)
    finally:
        np.random.set_state(state)
    return point["x"], interval["x"][0], interval["x"][1]


# ============================================================================ runs


@dataclasses.dataclass
class Run:
    """One run directory: its labels and its metrics as series."""

    path: pathlib.Path
    experiment: str
    task: str
    method: str
    seed: str
    suite: str  # "dmc", "crafter", "maze" or "other"
    porosity: float | None  # maze runs only
    series: dict[str, tuple[np.ndarray, np.ndarray]]  # metric -> (steps [T] ascending, values [T])

    def has(self, metric: str) -> bool:
        return metric in self.series


def read_metrics(path: pathlib.Path) -> list[dict]:
    """The lines of a metrics.jsonl; undecodable lines (a run still writing) are skipped, and
    where ``step`` goes backwards (a resumed run) the earlier lines from that step on are dropped."""
    records: list[dict] = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if not isinstance(record, dict) or not isinstance(record.get("step"), (int, float)):
            continue
        if records and record["step"] < records[-1]["step"]:
            records = [r for r in records if r["step"] < record["step"]]
        records.append(record)
    return records


def to_series(records: Iterable[dict]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Records -> metric -> (steps [T], values [T]) with the finite numeric values, in step order."""
    steps: dict[str, list[float]] = {}
    values: dict[str, list[float]] = {}
    for record in records:
        for key, value in record.items():
            if key != "step" and isinstance(value, (int, float)) and math.isfinite(value):
                steps.setdefault(key, []).append(float(record["step"]))
                values.setdefault(key, []).append(float(value))
    out = {}
    for key in steps:
        order = np.argsort(steps[key], kind="stable")
        out[key] = (np.asarray(steps[key])[order], np.asarray(values[key])[order])
    return out


def read_config(run_dir: pathlib.Path) -> dict:
    """The run's config.yaml as a dict; {} where it is missing or unreadable."""
    path = run_dir / "config.yaml"
    if not path.exists():
        return {}
    try:
        from ruamel.yaml import YAML

        config = YAML(typ="safe").load(path.read_text())
    except Exception:  # noqa: BLE001 - labels then come from the path alone
        return {}
    return config if isinstance(config, dict) else {}


def suite_of(name: str) -> str | None:
    return next((suite for suite in SUITES if name.startswith(suite)), None)


def porosity_of(task: str, config: dict) -> float | None:
    """``maze_p<float>`` in the task directory's name, else config.yaml's ``maze: porosity:``."""
    match = MAZE_TASK.match(task)
    if match:
        return float(match.group(1))
    value = (config.get("maze") or {}).get("porosity")
    return float(value) if isinstance(value, (int, float)) else None


def run_labels(run_dir: pathlib.Path, root: pathlib.Path) -> tuple[str, str, str, str]:
    """(experiment, task, method, seed): the last four levels of ``run_dir``, counted below
    ``root`` where there are at least four and continued above it otherwise."""
    relative = run_dir.relative_to(root).parts
    if len(relative) >= 4:
        return ("/".join(relative[:-3]), *relative[-3:])
    parts = ("",) * 4 + root.resolve().parts + relative
    return tuple(parts[-4:])


def find_runs(roots: Sequence[str]) -> list[Run]:
    """Every run below the roots (each metrics.jsonl once). Raises UsageError for a root that
    does not exist or holds no metrics.jsonl."""
    runs, seen = [], set()
    for root_name in roots:
        root = pathlib.Path(root_name)
        if not root.exists():
            raise UsageError(f"root '{root_name}' does not exist")
        if not root.is_dir():
            raise UsageError(f"root '{root_name}' is not a directory; give the folder that holds the runs")
        files = sorted(root.rglob("metrics.jsonl"))
        if not files:
            raise UsageError(f"no metrics.jsonl under '{root_name}'")
        for path in files:
            if path.resolve() in seen:
                continue
            seen.add(path.resolve())
            series = to_series(read_metrics(path))
            if not series:
                print(f"note: {path} holds no metrics; left out")
                continue
            experiment, task, method, seed = run_labels(path.parent, root)
            config = read_config(path.parent)
            suite = suite_of(task) or suite_of(str(config.get("task", ""))) or "other"
            porosity = porosity_of(task, config) if suite == "maze" else None
            runs.append(Run(path.parent, experiment, task, method, seed, suite, porosity, series))
    if not runs:
        raise UsageError(f"no metrics in any metrics.jsonl under {', '.join(repr(r) for r in roots)}")
    return runs


def is_ablation(experiment_runs: Sequence[Run]) -> bool:
    """An experiment is an ablation or a sweep when its name says so (ABLATION_EXPERIMENTS) or one
    of its methods is a variant (ABLATION_METHOD: plan_mpc, meta_*, score_*, plan_N16, plan_L4, ...)."""
    name = experiment_runs[0].experiment.lower()
    if any(token in name for token in ABLATION_EXPERIMENTS):
        return True
    return any(ABLATION_METHOD.search(run.method) for run in experiment_runs)


def group(runs: Iterable[Run], key: Callable[[Run], object]) -> dict:
    out: dict = {}
    for run in runs:
        out.setdefault(key(run), []).append(run)
    return out


def task_order(task: str) -> tuple:
    """Sort key: maze by porosity, DMC tasks in the paper's grid order, the rest by name."""
    bare = task.removeprefix("dmc_")
    if bare in DMC_ORDER:
        return (0, DMC_ORDER.index(bare), task)
    match = MAZE_TASK.match(task)
    return (1, float(match.group(1)), task) if match else (2, 0, task)


def main_metric(run: Run) -> str:
    return MAIN_METRIC.get(run.suite, "episode_return")


# ============================================================================ aggregation


@dataclasses.dataclass
class Curve:
    """One method's aggregate curve in one panel: x, y, low, high are [G]."""

    x: np.ndarray
    y: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n_seeds: int
    stat: str
    band: str


@dataclasses.dataclass
class Settings:
    window: float  # rolling-mean window and final window, as a fraction of a run's step span
    points: int  # grid size
    sem_k: float  # band half-width in SEMs
    use_iqm: bool
    reps: int  # bootstrap resamples
    common_steps: bool = False  # final values up to the step every run of the task reached


def seed_matrix(runs: Sequence[Run], metric: str, settings: Settings, grid: np.ndarray | None = None):
    """The smoothed curves of the seeds that log ``metric``, on a common grid ->
    (grid [G], curves [S, G], seeds [S]), or None when no run logs it or the ranges do not overlap."""
    smoothed = []
    for run in runs:
        if run.has(metric):
            steps, values = run.series[metric]
            smoothed.append((run.seed, steps, rolling_mean(steps, values, settings.window * (steps[-1] - steps[0]))))
    if not smoothed:
        return None
    if grid is None:
        grid = common_grid([steps for _, steps, _ in smoothed], settings.points)
        ends = [steps[-1] for _, steps, _ in smoothed]
        if min(ends) < 0.9 * max(ends):
            print(
                f"note: {runs[0].experiment}/{runs[0].task}/{runs[0].method}: seeds end between steps "
                f"{min(ends):.0f} and {max(ends):.0f}; the curve stops at the shortest"
            )
    if grid.size == 0:
        return None
    curves = np.stack([resample(steps, values, grid) for _, steps, values in smoothed])
    return grid, curves, [seed for seed, _, _ in smoothed]


def aggregate(grid: np.ndarray, curves: np.ndarray, settings: Settings) -> Curve:
    """Seeds' curves [S, G] -> mean +- k SEM, or IQM with its 95% bootstrap CI (``--iqm``)."""
    if settings.use_iqm:
        center, low, high = iqm_interval(curves, settings.reps)
        return Curve(grid, center, low, high, len(curves), "iqm", "bootstrap 95% CI")
    center, spread = curves.mean(axis=0), settings.sem_k * sem(curves, axis=0)
    return Curve(grid, center, center - spread, center + spread, len(curves), "mean", f"+-{settings.sem_k:g} SEM")


def method_curve(runs: Sequence[Run], metric: str, settings: Settings) -> Curve | None:
    matrix = seed_matrix(runs, metric, settings)
    return None if matrix is None else aggregate(matrix[0], matrix[1], settings)


def curve_rows(run: Run, metric: str, curve: Curve, **extra) -> list[dict]:
    return [
        dict(
            experiment=run.experiment,
            task=run.task,
            method=run.method,
            metric=metric,
            seed="aggregate",
            stat=curve.stat,
            band=curve.band,
            x=x,
            y=y,
            low=lo,
            high=hi,
            n_seeds=curve.n_seeds,
            **extra,
        )
        for x, y, lo, hi in zip(curve.x, curve.y, curve.low, curve.high)
    ]


# ============================================================================ drawing


def method_colors(runs: Sequence[Run]) -> dict[str, tuple]:
    """One fixed colour per method name across all figures."""
    palette = plt.get_cmap("tab10").colors
    return {method: palette[i % len(palette)] for i, method in enumerate(sorted({r.method for r in runs}))}


def panel_grid(n: int, ncols: int = 3, size: tuple[float, float] = (4.2, 3.0)):
    """A figure with n panels, up to ncols per row -> (figure, the n axes in reading order)."""
    ncols = min(ncols, n)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(size[0] * ncols, size[1] * nrows), squeeze=False)
    flat = list(axes.ravel())
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


def finish(fig, axes) -> None:
    """One legend for the figure (methods), below the panels."""
    handles: dict[str, object] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, handle)
    if handles:
        fig.legend(
            handles.values(),
            handles.keys(),
            loc="lower center",
            ncol=min(len(handles), 5),
            bbox_to_anchor=(0.5, 0.0),
            frameon=False,
        )
    fig.tight_layout(rect=(0, min(0.2, 0.4 / fig.get_figheight()) if handles else 0, 1, 1))


def steps_axis(ax) -> None:
    """x axis in environment steps, ticks as 50k / 1.5M."""

    def label(value, _):
        for scale, suffix in ((1e6, "M"), (1e3, "k")):
            if abs(value) >= scale:
                return f"{value / scale:g}{suffix}"
        return f"{value:g}"

    ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(label))
    ax.set_xlabel("environment steps")


def draw_band(ax, curve: Curve, color, label: str) -> None:
    ax.plot(curve.x, curve.y, color=color, lw=1.5, label=label)
    ax.fill_between(curve.x, curve.low, curve.high, color=color, alpha=0.2, lw=0)


@dataclasses.dataclass
class Panel:
    title: str
    metric: str
    runs: list[Run]


def curves_figure(
    panels: Sequence[Panel],
    settings: Settings,
    colors: dict,
    ylabel: str | None = None,
    ncols: int = 3,
    size: tuple[float, float] = (4.2, 3.0),
):
    """Learning curves: one panel per Panel, one line + band per method -> (figure, CSV rows)."""
    drawn = [
        (
            p,
            {
                m: c
                for m, c in (
                    (m, method_curve(rs, p.metric, settings))
                    for m, rs in sorted(group(p.runs, lambda r: r.method).items())
                )
                if c
            },
        )
        for p in panels
    ]
    drawn = [(p, curves) for p, curves in drawn if curves]
    if not drawn:
        raise Skip(f"no run logs {', '.join(sorted({p.metric for p in panels}))}")
    fig, axes = panel_grid(len(drawn), ncols, size)
    rows = []
    for ax, (panel, curves) in zip(axes, drawn):
        for method, curve in curves.items():
            draw_band(ax, curve, colors[method], method)
            rows += curve_rows(next(r for r in panel.runs if r.method == method), panel.metric, curve)
        ax.set_title(panel.title, fontsize=10)
        steps_axis(ax)
        ax.set_ylabel(ylabel or panel.metric)
        ax.grid(alpha=0.3)
    finish(fig, axes)
    return fig, rows


# ============================================================================ figures


def learning_curves(runs: list[Run], settings: Settings, colors: dict, metric: str | None = None):
    """Per task, the main metric (or ``metric``) of every method."""
    panels = [
        Panel(task, metric or main_metric(rs[0]), rs)
        for task, rs in sorted(group(runs, lambda r: r.task).items(), key=lambda kv: task_order(kv[0]))
    ]
    return curves_figure(panels, settings, colors)


def maze_porosity(runs: list[Run], settings: Settings, colors: dict):
    """Final-window episode length per method vs porosity: mean +-k SEM over seeds, seeds as dots."""
    maze = [r for r in runs if r.suite == "maze" and r.porosity is not None and r.has("episode_length")]
    if len({r.porosity for r in maze}) < 2:
        raise Skip(
            "needs maze runs with episode_length at two porosities or more "
            "(task maze_p<float> or config.yaml maze.porosity)"
        )
    fig, ax = plt.subplots(figsize=(5.5, 4.0))
    rows = []
    for method, method_runs in sorted(group(maze, lambda r: r.method).items()):
        method_rows = []
        for porosity, seeds in sorted(group(method_runs, lambda r: r.porosity).items()):
            finals = np.array([final_window_value(*r.series["episode_length"], settings.window) for r in seeds])
            mean, spread = finals.mean(), settings.sem_k * sem(finals)
            base = dict(
                experiment=seeds[0].experiment, task=seeds[0].task, method=method, metric="episode_length", x=porosity
            )
            method_rows += [
                dict(base, seed=r.seed, stat="final_window_mean", band="", y=v, low=math.nan, high=math.nan, n_seeds=1)
                for r, v in zip(seeds, finals)
            ]
            method_rows.append(
                dict(
                    base,
                    seed="aggregate",
                    stat="mean",
                    band=f"+-{settings.sem_k:g} SEM",
                    y=mean,
                    low=mean - spread,
                    high=mean + spread,
                    n_seeds=len(finals),
                )
            )
        # drawn from the rows, so the CSV holds exactly what is plotted
        per_seed = [r for r in method_rows if r["seed"] != "aggregate"]
        means = [r for r in method_rows if r["seed"] == "aggregate"]
        ax.scatter([r["x"] for r in per_seed], [r["y"] for r in per_seed], color=colors[method], s=10, alpha=0.4, lw=0)
        ax.errorbar(
            [r["x"] for r in means],
            [r["y"] for r in means],
            yerr=np.nan_to_num([r["high"] - r["y"] for r in means]),
            color=colors[method],
            marker="o",
            capsize=3,
            label=method,
        )
        rows += method_rows
    ax.set_xlabel("porosity (lower = harder maze)")
    ax.set_ylabel(f"episode length, final {settings.window:.0%} of training")
    ax.set_title(f"{runs[0].experiment}: maze episode length vs porosity", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig, rows


def crafter_curves(runs: list[Run], settings: Settings, colors: dict):
    """Per Crafter task: episode return and crafter_score."""
    tasks = sorted(group([r for r in runs if r.suite == "crafter"], lambda r: r.task).items())
    panels = [
        Panel(f"{task}: {metric}", metric, rs) for task, rs in tasks for metric in ("episode_return", "crafter_score")
    ]
    return curves_figure(panels, settings, colors, ncols=2)


def crafter_achievements(runs: list[Run], settings: Settings, colors: dict, prefix: str):
    """One panel per achievement (``<prefix><name>`` found in the runs), one line per method."""
    names = sorted({k.removeprefix(prefix) for r in runs for k in r.series if k.startswith(prefix)})
    if not names:
        raise Skip(f"no run logs {prefix}<achievement>")
    ylabel = "success rate (%)" if prefix.startswith("success") else "count per episode"
    return curves_figure(
        [Panel(name, prefix + name, runs) for name in names], settings, colors, ylabel=ylabel, ncols=5, size=(3.2, 2.5)
    )


def ablations(experiments: dict[str, list[Run]], settings: Settings, colors: dict):
    """One panel per (experiment, task) of every ablation experiment, main metric."""
    chosen = {name: rs for name, rs in experiments.items() if is_ablation(rs)}
    if not chosen:
        raise Skip(
            f"no experiment is an ablation (a name with {'/'.join(ABLATION_EXPERIMENTS)} "
            f"or a method matching {ABLATION_METHOD.pattern})"
        )
    panels = [
        Panel(f"{name}/{task}", main_metric(rs[0]), rs)
        for name, runs in sorted(chosen.items())
        for task, rs in sorted(group(runs, lambda r: r.task).items(), key=lambda kv: task_order(kv[0]))
    ]
    return curves_figure(panels, settings, colors)


def planner_metric(runs: list[Run], settings: Settings, colors: dict, prefix: str, ylabel: str):
    """The Planner Metrics appendix: per task and method, the seeds' mean of ``<prefix>_mean``
    (solid), +- the seeds' mean of ``<prefix>_std`` (band), the seeds' mean of ``<prefix>_max`` (dotted)."""
    planned = [r for r in runs if r.has(f"{prefix}_mean")]
    if not planned:
        raise Skip(f"no run logs {prefix}_mean")
    tasks = sorted(group(planned, lambda r: r.task).items(), key=lambda kv: task_order(kv[0]))
    fig, axes = panel_grid(len(tasks))
    rows, missing_std = [], set()
    for ax, (task, task_runs) in zip(axes, tasks):
        for method, rs in sorted(group(task_runs, lambda r: r.method).items()):
            matrix = seed_matrix(rs, f"{prefix}_mean", settings)
            if matrix is None:
                continue
            grid, means, _ = matrix
            mean = means.mean(axis=0)
            std = seed_matrix(rs, f"{prefix}_std", settings, grid)
            peak = seed_matrix(rs, f"{prefix}_max", settings, grid)
            color = colors[method]
            ax.plot(grid, mean, color=color, lw=1.5, label=method)
            base = dict(experiment=rs[0].experiment, task=task, method=method, seed="aggregate", n_seeds=len(means))
            if std is not None:
                band = np.nanmean(std[1], axis=0)
                ax.fill_between(grid, mean - band, mean + band, color=color, alpha=0.2, lw=0)
                low, high, band_name = mean - band, mean + band, "+-1 per-episode std (seed mean)"
            else:
                missing_std.add(method)
                low = high = np.full_like(mean, np.nan)
                band_name = ""
            rows += [
                dict(base, metric=f"{prefix}_mean", stat="mean", band=band_name, x=x, y=y, low=lo, high=hi)
                for x, y, lo, hi in zip(grid, mean, low, high)
            ]
            if peak is not None:
                peak_mean = np.nanmean(peak[1], axis=0)
                ax.plot(grid, peak_mean, color=color, lw=1.0, ls=":")
                rows += [
                    dict(base, metric=f"{prefix}_max", stat="mean", band="", x=x, y=y, low=math.nan, high=math.nan)
                    for x, y in zip(grid, peak_mean)
                ]
        ax.set_title(f"{task} (dotted: mean episode max)", fontsize=10)
        steps_axis(ax)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    if missing_std:
        print(f"note: {prefix}_std not logged by {', '.join(sorted(missing_std))}: band omitted")
    finish(fig, axes)
    return fig, rows


# ============================================================================ table


def until_step(steps: np.ndarray, values: np.ndarray, end: float) -> tuple[np.ndarray, np.ndarray]:
    """One series cut at ``end``: steps [T], values [T] -> the points with step <= end."""
    keep = np.asarray(steps) <= end
    return np.asarray(steps)[keep], np.asarray(values)[keep]


def final_table(runs: list[Run], settings: Settings, extra_metrics: Sequence[str]) -> tuple[str, list[dict]]:
    """Final-window values per experiment, task, metric and method -> (Markdown, CSV rows):
    mean +- 1 SEM across seeds and, when rliable is importable, IQM [95% stratified-bootstrap CI]."""
    have_rliable = rliable_library() is not None
    rows = []
    for (experiment, task), rs in sorted(
        group(runs, lambda r: (r.experiment, r.task)).items(), key=lambda kv: (kv[0][0], task_order(kv[0][1]))
    ):
        metrics = [main_metric(rs[0]), *TABLE_METRICS.get(rs[0].suite, ()), *extra_metrics]
        for metric in dict.fromkeys(metrics):
            logged = [r for r in rs if r.has(metric)]
            if not logged:
                continue
            # --common_steps: every method's final window ends where the task's shortest run ends, so
            # runs that a time budget stopped at different steps are compared at equal experience.
            end = min(r.series[metric][0][-1] for r in logged) if settings.common_steps else math.inf
            for method, seeds in sorted(group(logged, lambda r: r.method).items()):
                finals = np.array(
                    [final_window_value(*until_step(*r.series[metric], end), settings.window) for r in seeds]
                )
                last = max(min(r.series[metric][0][-1], end) for r in seeds)
                row = dict(
                    experiment=experiment,
                    task=task,
                    metric=metric,
                    method=method,
                    n_seeds=len(finals),
                    until_step=float(last),
                    mean=float(finals.mean()),
                    sem=float(sem(finals)),
                    seeds=" ".join(r.seed for r in seeds),
                    iqm=math.nan,
                    iqm_low=math.nan,
                    iqm_high=math.nan,
                )
                if have_rliable:
                    center, low, high = iqm_interval(finals[:, None], settings.reps)
                    row.update(iqm=float(center[0]), iqm_low=float(low[0]), iqm_high=float(high[0]))
                rows.append(row)
    lines = [
        f"Final values: each seed's mean over the last {settings.window:.0%} of its steps"
        + (
            " up to the step every run of its task reached (--common_steps; column until_step)"
            if settings.common_steps
            else ""
        )
        + "; "
        "mean ± 1 SEM across seeds"
        + (", IQM [95% stratified-bootstrap CI] (rliable)." if have_rliable else " (rliable not importable: no IQM)."),
        "Maze episode_length: lower is better.",
        "",
        "| experiment | task | metric | method | seeds | mean ± SEM |" + (" IQM [95% CI] |" if have_rliable else ""),
        "| --- | --- | --- | --- | --- | --- |" + (" --- |" if have_rliable else ""),
    ]
    for row in rows:
        line = (
            f"| {row['experiment']} | {row['task']} | {row['metric']} | {row['method']} | {row['n_seeds']} "
            f"| {row['mean']:.4g} ± {row['sem']:.2g} |"
        )
        if have_rliable:
            line += f" {row['iqm']:.4g} [{row['iqm_low']:.4g}, {row['iqm_high']:.4g}] |"
        lines.append(line.replace("± nan", "± n/a"))
    return "\n".join(lines) + "\n", rows


# ============================================================================ output


def write_csv(path: pathlib.Path, rows: Sequence[dict], columns: Sequence[str]) -> None:
    """Rows as CSV; NaN becomes an empty cell."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()})


class Report:
    """Draws figures into ``out`` and keeps a line for each written or skipped one."""

    def __init__(self, out: pathlib.Path):
        self.out, self.written, self.skipped = out, [], []

    def figure(self, name: str, build: Callable[[], tuple]) -> None:
        try:
            fig, rows = build()
        except Skip as why:
            self.skipped.append(name)
            print(f"skipped {name}: {why}")
            return
        stem = re.sub(r"[^A-Za-z0-9_.=-]+", "_", name)
        fig.savefig(self.out / f"{stem}.png", dpi=120)
        plt.close(fig)
        write_csv(self.out / f"{stem}.csv", rows, CSV_COLUMNS)
        self.written.append(stem)
        print(f"wrote {self.out / stem}.png and .csv ({len(rows)} rows)")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "roots", nargs="+", help="directories holding <experiment>/<task>/<method>/<seed>/metrics.jsonl"
    )
    parser.add_argument("--out", default="figures", help="output folder for PNGs, CSVs and the table")
    parser.add_argument("--sem", type=float, default=1.0, help="band half-width in SEMs (the paper's DMC figures: 2)")
    parser.add_argument("--iqm", action="store_true", help="curves as IQM with 95%% stratified-bootstrap CIs (rliable)")
    parser.add_argument(
        "--window", type=float, default=0.1, help="rolling-mean and final window, fraction of a run's steps"
    )
    parser.add_argument("--points", type=int, default=200, help="grid points per curve")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap resamples for IQM intervals")
    parser.add_argument(
        "--common_steps",
        action="store_true",
        help="final values up to the step every run of a task reached (runs a time budget cut)",
    )
    parser.add_argument("--metric", action="append", default=[], help="also draw curves_<exp>_<metric> (repeatable)")
    args = parser.parse_args(argv)
    if not 0 <= args.window <= 1 or args.points < 1 or args.reps < 1 or args.sem < 0:
        parser.error("need 0 <= --window <= 1, --points >= 1, --reps >= 1, --sem >= 0")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        if plt is None:
            raise UsageError(f"matplotlib is not installed: {INSTALL_HINT}")
        if args.iqm and rliable_library() is None:
            raise UsageError(f"--iqm needs rliable, which is not importable: {INSTALL_HINT}")
        runs = find_runs(args.roots)
    except UsageError as error:
        print(f"plot.py: error: {error}", file=sys.stderr)
        return 2
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    settings = Settings(args.window, args.points, args.sem, args.iqm, args.reps, args.common_steps)
    colors = method_colors(runs)
    experiments = group(runs, lambda r: r.experiment)
    print(f"{len(runs)} runs: " + ", ".join(f"{name} ({len(rs)})" for name, rs in sorted(experiments.items())))

    report = Report(out)
    for name, rs in sorted(experiments.items()):
        report.figure(f"curves_{name}", lambda: learning_curves(rs, settings, colors))
        report.figure(f"eval_{name}", lambda: learning_curves(rs, settings, colors, "eval_return"))
        if any(r.suite == "maze" for r in rs):
            report.figure(f"maze_porosity_{name}", lambda: maze_porosity(rs, settings, colors))
        if any(r.suite == "crafter" for r in rs):
            report.figure(f"crafter_{name}", lambda: crafter_curves(rs, settings, colors))
            for task, task_runs in sorted(group([r for r in rs if r.suite == "crafter"], lambda r: r.task).items()):
                for kind, prefix in (("success_rates", "success_rate_"), ("achievement_counts", "log_achievement_")):
                    report.figure(
                        f"crafter_{kind}_{name}_{task}",
                        lambda: crafter_achievements(task_runs, settings, colors, prefix),
                    )
        report.figure(
            f"replan_prob_{name}",
            lambda: planner_metric(rs, settings, colors, "plan_replan_prob", "replan probability"),
        )
        report.figure(
            f"plan_length_{name}",
            lambda: planner_metric(rs, settings, colors, "plan_length", "steps before replanning"),
        )
        for metric in args.metric:
            report.figure(f"curves_{name}_{metric}", lambda: learning_curves(rs, settings, colors, metric))
    report.figure("ablations", lambda: ablations(experiments, settings, colors))

    markdown, rows = final_table(runs, settings, args.metric)
    (out / "final_table.md").write_text(markdown)
    write_csv(
        out / "final_table.csv",
        rows,
        (
            "experiment",
            "task",
            "metric",
            "method",
            "n_seeds",
            "mean",
            "sem",
            "iqm",
            "iqm_low",
            "iqm_high",
            "seeds",
            "until_step",
        ),
    )
    print(f"wrote {out / 'final_table.md'} and .csv ({len(rows)} rows)")
    print(f"{len(report.written)} figures written, {len(report.skipped)} skipped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
