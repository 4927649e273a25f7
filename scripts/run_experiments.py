"""Run the paper's named experiments (experiments.yaml): expand the grid, skip finished runs, run the
rest as one subprocess each, locally or on Ray, and summarise.

    python scripts/run_experiments.py --list
    python scripts/run_experiments.py maze_porosity --dry-run
    python scripts/run_experiments.py maze_porosity_small --steps 500 --seeds 2 --root /tmp/exp
    python scripts/run_experiments.py dmc --backend ray --address auto

Each run's logdir is ``<root>/<experiment>/<task>/<method>/<seed>``; its stdout and stderr go to
``<logdir>/run.log`` (appended: a resumed run keeps its history). A run whose ``done.json`` (written
by dreamer.py after its final checkpoint) shows it reached the steps, or spent the time budget, it
is asked for is skipped; any other run is (re)launched on its logdir, which dreamer.py resumes.
``--collected DIR`` also skips runs whose done marker was copied into committed results laid out
the same way (``results/cpu/runs``): a campaign that spans machines trains only what is missing.

Local backend: ``--workers`` processes at a time (default: one per GPU, else one per CPU core),
each its own subprocess (DMC and MiniWorld must not share a process: their OpenGL contexts clash),
with ``OMP_NUM_THREADS = cores // workers`` (or ``--threads``, or the runner's own
``OMP_NUM_THREADS`` when set) and, on a GPU machine, one GPU each. Ray backend: each
run is one Ray task (``--cpus-per-run``, ``--gpus-per-run``) that launches the same command; the
repository and its virtual environment must sit at the same path on every node.
Exit status: 0 when no run failed, 1 when one did, 130 when interrupted (Ctrl-C stops the running
runs with SIGTERM, so they checkpoint; rerun the same command to resume).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import dataclasses
import functools
import os
import pathlib
import queue
import shlex
import signal
import subprocess
import sys
import threading
import time
from typing import Any, Iterable, Mapping, Sequence

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import dreamer  # noqa: E402
import tools  # noqa: E402

EXPERIMENTS_PATH = ROOT / "experiments.yaml"
SMALL = "_small"
SMALL_SEEDS = 3
LOG_NAME = "run.log"


class ExperimentError(ValueError):
    """A problem in experiments.yaml or on the command line, reported in one line."""


# --------------------------------------------------------------------------- the grid


@dataclasses.dataclass(frozen=True)
class Run:
    """One training run: what it is (experiment/task/method/seed) and the command that trains it."""

    experiment: str
    task: str
    method: str
    seed: int
    script: str  # relative to the repository root
    configs: tuple[str, ...]  # config blocks, in order
    overrides: tuple[str, ...]  # --key value pairs, before --seed/--logdir
    logdir: pathlib.Path

    @property
    def name(self) -> str:
        return f"{self.experiment}/{self.task}/{self.method}/{self.seed}"

    @property
    def log_path(self) -> pathlib.Path:
        return self.logdir / LOG_NAME

    @property
    def config_args(self) -> list[str]:
        """The arguments after the script: what dreamer.py (or ppo.py) parses."""
        return ["--configs", *self.configs, *self.overrides, "--seed", str(self.seed), "--logdir", str(self.logdir)]

    def command(self, python: str = sys.executable) -> list[str]:
        return [python, self.script, *self.config_args]


def load_experiments(path: pathlib.Path = EXPERIMENTS_PATH) -> dict[str, Any]:
    spec = tools.read_blocks(path)
    for section in ("methods", "suites", "experiments"):
        if not isinstance(spec.get(section), dict):
            raise ExperimentError(f"{path}: no '{section}:' mapping")
    return spec


def experiment_names(spec: Mapping[str, Any]) -> list[str]:
    names = list(spec["experiments"])
    return [n for name in names for n in (name, name + SMALL)]


def _flatten_set(overrides: Mapping[str, Any] | None, prefix: str = "") -> list[str]:
    """``{encoder: {cnn_depth: 16}, maze.porosity: 0.1}`` -> ``--encoder.cnn_depth 16 --maze.porosity 0.1``."""
    args = []
    for key, value in (overrides or {}).items():
        if isinstance(value, Mapping):
            args += _flatten_set(value, f"{prefix}{key}.")
        else:
            args += [f"--{prefix}{key}", _format_value(value)]
    return args


def _format_value(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_format_value(v) for v in value) + "]"
    return str(value)


def parse_set(items: Iterable[str]) -> list[str]:
    """``["train_ratio=64", "maze.porosity=0.2"]`` -> ``["--train_ratio", "64", "--maze.porosity", "0.2"]``."""
    args = []
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip().removeprefix("--")
        if not sep or not key:
            raise ExperimentError(f"--set expects key=value (e.g. --set train_ratio=64), got '{item}'")
        args += [f"--{key}", value]
    return args


def _resolve(configs: Sequence[str], overrides: Sequence[str]):
    """The run's resolved config, or None when it does not load (the run will fail and say why)."""
    return _resolve_cached(tuple(configs), tuple(overrides))


@functools.lru_cache(maxsize=None)
def _resolve_cached(configs: tuple[str, ...], overrides: tuple[str, ...]):
    try:
        return tools.load_config(list(configs), list(overrides))
    except (tools.ConfigError, KeyError, TypeError):
        return None


def expand(
    spec: Mapping[str, Any],
    experiment: str,
    root: pathlib.Path,
    *,
    steps: float | None = None,
    seeds: int | None = None,
    sets: Sequence[str] = (),
    blocks: Sequence[str] = (),
    methods: Sequence[str] | None = None,
    tasks: Sequence[str] | None = None,
) -> list[Run]:
    """Every run of ``experiment`` (a name of experiments.yaml, or NAME_small).

    ``steps``: overrides every run's ``steps`` (before a method's ``steps_scale``); ``seeds``: the
    first this many seeds; ``sets``: extra ``--key value`` pairs for every run; ``blocks``: config
    blocks appended to every run's ``--configs``; ``methods``/``tasks``: keep only these.
    """
    small = experiment.endswith(SMALL) and experiment not in spec["experiments"]
    base = experiment[: -len(SMALL)] if small else experiment
    if base not in spec["experiments"]:
        import difflib

        close = difflib.get_close_matches(experiment, experiment_names(spec), n=3)
        raise ExperimentError(
            f"unknown experiment '{experiment}'; closest: {', '.join(close) or '(none)'} (--list shows them all)"
        )
    unknown = [m for m in (methods or []) if m not in spec["methods"]]
    if unknown:
        raise ExperimentError(f"unknown method(s) {', '.join(unknown)}; methods: {', '.join(spec['methods'])}")
    root = pathlib.Path(root).expanduser().resolve()
    runs = []
    for group in spec["experiments"][base]["groups"]:
        suite_name = group["suite"]
        if suite_name not in spec["suites"]:
            raise ExperimentError(f"experiment '{base}': unknown suite '{suite_name}'")
        suite = spec["suites"][suite_name]
        form = suite.get("small", {}) if small else suite
        suite_blocks = list(form.get("blocks", suite["blocks"]))
        suite_set = _flatten_set(form.get("set"))
        all_seeds = list(suite["seeds"])[: SMALL_SEEDS if small else None]
        group_seeds = all_seeds[:seeds] if seeds else all_seeds
        group_tasks = group["tasks"]
        task_items = (
            list(group_tasks.items()) if isinstance(group_tasks, Mapping) else [(t, {"task": t}) for t in group_tasks]
        )
        for task, task_set in task_items:
            if tasks and task not in tasks:
                continue
            for method in group["methods"]:
                if methods and method not in methods:
                    continue
                if method not in spec["methods"]:
                    raise ExperimentError(f"experiment '{base}': unknown method '{method}'")
                m = spec["methods"][method]
                configs = (*suite_blocks, *m.get("blocks", []), *blocks)
                overrides = [*suite_set, *_flatten_set(task_set), *_flatten_set(m.get("set")), *parse_set(sets)]
                run_steps = steps
                scale = float(m.get("steps_scale", 1.0))
                if scale != 1.0:
                    config = _resolve(configs, overrides) if steps is None else None
                    base_steps = steps if steps is not None else (config.steps if config is not None else None)
                    run_steps = None if base_steps is None else float(base_steps) * scale
                if run_steps is not None:
                    overrides += ["--steps", str(int(float(run_steps)))]  # frames: a whole number
                for seed in group_seeds:
                    logdir = root / experiment / task / method / str(seed)
                    runs.append(
                        Run(
                            experiment,
                            task,
                            method,
                            int(seed),
                            m.get("script", "dreamer.py"),
                            tuple(configs),
                            tuple(overrides),
                            logdir,
                        )
                    )
    return runs


# --------------------------------------------------------------------------- finished or not


def exit_status(run: Run, code: int) -> str:
    """``done`` for a run that exited 0 and finished (its done marker), ``interrupted`` for one
    that exited 0 without finishing (stopped by a signal from elsewhere: rerun to resume),
    ``failed`` otherwise."""
    if code != 0:
        return "failed"
    return "done" if is_finished(run) else "interrupted"


def collected_dir(run: Run, collected: pathlib.Path) -> pathlib.Path:
    """Where a collect script copies ``run``'s metrics and done marker under ``collected``."""
    return collected / run.experiment / run.task / run.method / str(run.seed)


def is_finished(run: Run, collected: pathlib.Path | None = None) -> bool:
    """True when the run's done marker shows it reached the frames its config asks for, or spent its
    time budget. A marker from a shorter run (the steps were raised since) does not count.

    ``collected``: a folder of committed results laid out as the root is
    (``collected/<experiment>/<task>/<method>/<seed>/done.json``, e.g. ``results/cpu/runs``); a run
    whose copied marker there shows it finished counts as finished too, so a campaign resumed on a
    fresh machine (no logdirs) does not train its committed runs again."""
    markers = [tools.read_done_marker(run.logdir)]
    if collected is not None:
        markers.append(tools.read_done_marker(collected_dir(run, collected)))
    markers = [m for m in markers if m is not None]
    if not markers:
        return False
    config = _resolve(run.configs, run.overrides)  # the seed changes neither steps nor time_budget
    if config is None:
        return False
    target = dreamer.Schedule.from_config(config).total_steps * config.action_repeat  # frames, as the run counts
    budget = tools.parse_duration(config.time_budget)
    return any(
        float(m.get("frames", -1)) >= target or (budget is not None and float(m.get("elapsed_s", 0.0)) >= budget)
        for m in markers
    )


# --------------------------------------------------------------------------- launching


def launch(command: Sequence[str], cwd: str, log_path: str, env_updates: Mapping[str, str], on_start=None) -> int:
    """Run ``command`` with its output appended to ``log_path``; return its exit status.

    Stdlib only (it also runs inside Ray workers). ``on_start(proc)`` is called once the child
    runs. An exception here (Ctrl-C, a Ray cancel) stops the child with SIGTERM first, so it
    writes its checkpoint.
    """
    import datetime
    import os as _os
    import subprocess as _subprocess

    _os.makedirs(_os.path.dirname(log_path), exist_ok=True)
    # the run dies with this process, even when it is SIGKILLed (tools.die_with_parent)
    env = {**_os.environ, **env_updates, "ETV_DIE_WITH_PARENT": str(_os.getpid())}
    with open(log_path, "ab") as log:
        stamp = datetime.datetime.now().isoformat(timespec="seconds")
        log.write(f"\n=== {stamp} {' '.join(command)}\n".encode())
        log.flush()
        proc = _subprocess.Popen(
            list(command),
            cwd=cwd,
            env=env,
            stdout=log,
            stderr=_subprocess.STDOUT,
            stdin=_subprocess.DEVNULL,
            start_new_session=True,
        )
        if on_start is not None:
            on_start(proc)
        try:
            return proc.wait()
        except BaseException:
            proc.terminate()
            try:
                proc.wait(timeout=120)
            except _subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            raise


def launch_timed(command: Sequence[str], cwd: str, log_path: str, env_updates: Mapping[str, str]) -> tuple[int, float]:
    """:func:`launch` -> (exit status, seconds the run took), for a Ray task (queueing not counted)."""
    import time as _time

    started = _time.monotonic()
    code = launch(command, cwd, log_path, env_updates)
    return code, _time.monotonic() - started


def thread_env(threads: int) -> dict[str, str]:
    return {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads), "PYTHONUNBUFFERED": "1"}


def default_threads(workers: int) -> int:
    """Threads per run: an OMP_NUM_THREADS the runner was given, else this machine's share."""
    given = os.environ.get("OMP_NUM_THREADS", "")
    return int(given) if given.isdigit() and int(given) > 0 else max(1, cpu_count() // workers)


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def gpu_count() -> int:
    try:
        import torch

        return torch.cuda.device_count()
    except Exception:
        return 0


@dataclasses.dataclass
class Outcome:
    run: Run
    status: str  # done, failed, interrupted
    seconds: float
    returncode: int | None = None
    retries: int = 0  # Ray: times the task was rerun after its worker died


def _format_seconds(seconds: float) -> str:
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}h{rest // 60:02d}m" if hours else f"{rest // 60}m{rest % 60:02d}s"


class Reporter:
    """One line per start and end of a run, numbered."""

    def __init__(self, total: int):
        self.total, self.finished, self._lock = total, 0, threading.Lock()

    def start(self, run: Run) -> None:
        print(f"start  {run.name}  ({run.log_path})", flush=True)

    def end(self, outcome: Outcome) -> None:
        with self._lock:
            self.finished += 1
            extra = f", exit {outcome.returncode}, see {outcome.run.log_path}" if outcome.status == "failed" else ""
            if outcome.retries:
                extra += f", {outcome.retries} {'retry' if outcome.retries == 1 else 'retries'} after a lost worker"
            print(
                f"[{self.finished}/{self.total}] {outcome.status:<6} {outcome.run.name} "
                f"({_format_seconds(outcome.seconds)}{extra})",
                flush=True,
            )


def run_local(runs: Sequence[Run], workers: int, threads: int, gpus: int) -> list[Outcome]:
    """At most ``workers`` subprocesses at a time; SIGINT/SIGTERM stop the running ones cleanly."""
    reporter = Reporter(len(runs))
    stop = threading.Event()
    slots: queue.Queue[int] = queue.Queue()
    for slot in range(workers):
        slots.put(slot)

    def job(run: Run) -> Outcome:
        if stop.is_set():
            return Outcome(run, "interrupted", 0.0)
        slot = slots.get()
        try:
            if stop.is_set():
                return Outcome(run, "interrupted", 0.0)
            env = thread_env(threads)
            if gpus:
                env["CUDA_VISIBLE_DEVICES"] = str(slot % gpus)
            reporter.start(run)
            started = time.monotonic()
            code = launch(run.command(), str(ROOT), str(run.log_path), env, on_start=children.append)
            status = "interrupted" if stop.is_set() else exit_status(run, code)
            outcome = Outcome(run, status, time.monotonic() - started, code)
            reporter.end(outcome)
            return outcome
        finally:
            slots.put(slot)

    # The children run in process groups of their own (setsid; a terminal's Ctrl-C reaches only this process):
    # on a signal, ask each running child to stop (SIGTERM: dreamer.py checkpoints and exits); a
    # second Ctrl-C kills them.
    children: list[subprocess.Popen] = []
    previous = {}

    def handle(signum, frame):
        again = stop.is_set() and signum == signal.SIGINT
        stop.set()
        if not again:
            print(
                f"\nstopping: {signal.Signals(signum).name} sent on to the running runs (they checkpoint); "
                f"rerun the same command to resume",
                file=sys.stderr,
                flush=True,
            )
        for proc in list(children):
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGKILL if again else signal.SIGTERM)

    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, handle)
    try:
        with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as pool:
            return list(pool.map(job, runs))
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def launch_count(log_path: pathlib.Path, offset: int) -> int:
    """How many launches (``=== <stamp> <command>`` lines, :func:`launch`) a run's log has past
    byte ``offset``: 1 for a run that started once, 1 + its retries for a retried Ray task."""
    try:
        with open(log_path, "rb") as log:
            log.seek(offset)
            return log.read().count(b"\n=== ")
    except OSError:
        return 0


def probe_root(root: str, token: str) -> tuple[str, bool]:
    """On a worker: (its hostname, whether it sees the driver's token file under ``root``)."""
    import os as _os
    import socket as _socket

    return _socket.gethostname(), _os.path.isfile(_os.path.join(root, token))


def check_root_visible(ray, root: pathlib.Path) -> None:
    """Every alive node must see ``root`` as the same folder as the driver: a retried run resumes
    only from its own logdir. The driver writes a token file there and one task per node looks for
    it; a node that does not see it is one line, before anything is submitted."""
    import uuid

    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    root.mkdir(parents=True, exist_ok=True)
    token = f".root_probe_{uuid.uuid4().hex}"
    (root / token).write_text("written by run_experiments.py's driver\n")
    try:
        probe = ray.remote(num_cpus=0)(probe_root)
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        refs = [
            probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote(
                str(root), token
            )
            for n in nodes
        ]
        blind = [host for host, seen in ray.get(refs, timeout=120) if not seen]
    finally:
        (root / token).unlink(missing_ok=True)
    if blind:
        raise ExperimentError(
            f"--root {root} is not the driver's folder on Ray node(s) {', '.join(sorted(set(blind)))}: "
            f"put --root on a filesystem every node mounts at the same path (a retried run "
            f"resumes only from its own logdir); nothing was submitted"
        )


def run_ray(
    runs: Sequence[Run],
    address: str | None,
    cpus: float,
    gpus: float | None,
    max_retries: int = 3,
    root: pathlib.Path | None = None,
) -> list[Outcome]:
    """One Ray task per run, each launching the run's subprocess on whichever node Ray picks. A task
    whose worker or node dies is rerun up to ``max_retries`` times with the same command on the same
    logdir, so it resumes from its checkpoint; ``root`` (the runs' root) is checked to be visible
    from every node first."""
    try:
        import ray
    except ImportError as error:
        raise ExperimentError(
            "--backend ray needs Ray: pip install -e '.[cluster]' (or pip install 'ray>=2.9')"
        ) from error
    owned = not ray.is_initialized()  # a Ray instance this call starts, it also shuts down
    if owned:
        ray.init(address=address, log_to_driver=False) if address else ray.init(log_to_driver=False)
    try:
        if __name__ != "__main__":  # imported (tests): Ray workers cannot import this script by name
            ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
        if root is not None:
            check_root_visible(ray, root)
        return _run_ray_tasks(ray, runs, cpus, gpus, max_retries)
    finally:
        if owned:
            ray.shutdown()


def _run_ray_tasks(ray, runs: Sequence[Run], cpus: float, gpus: float | None, max_retries: int) -> list[Outcome]:
    if gpus is None:
        gpus = 1.0 if ray.cluster_resources().get("GPU", 0) > 0 else 0.0
    # max_retries: Ray reruns a task whose worker process or node died (not one whose run exited
    # non-zero: that is the run's own failure, and rerunning it would fail the same way)
    task = ray.remote(launch_timed).options(num_cpus=cpus, num_gpus=gpus, max_retries=max_retries)
    env = thread_env(max(1, int(cpus)))
    reporter = Reporter(len(runs))
    pending, started, offsets = {}, {}, {}
    for run in runs:
        offsets[run] = run.log_path.stat().st_size if run.log_path.exists() else 0
        ref = task.remote(run.command(), str(ROOT), str(run.log_path), env)
        pending[ref], started[ref] = run, time.monotonic()
    print(
        f"submitted {len(runs)} Ray tasks ({cpus:g} CPU, {gpus:g} GPU each, up to {max_retries} retries "
        f"of a task whose worker dies)",
        flush=True,
    )
    outcomes = {}
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                run = pending.pop(ref)
                try:
                    code, seconds = ray.get(ref)
                except Exception as error:  # a task that Ray itself lost (node died, worker crashed)
                    print(f"{run.name}: Ray task failed: {type(error).__name__}: {error}", file=sys.stderr)
                    code, seconds = -1, time.monotonic() - started[ref]
                retries = max(0, launch_count(run.log_path, offsets[run]) - 1)
                outcome = Outcome(run, exit_status(run, code), seconds, code, retries)
                reporter.end(outcome)
                outcomes[run] = outcome
    except KeyboardInterrupt:
        print("\nstopping: cancelling the Ray tasks (their runs get SIGTERM and checkpoint)", file=sys.stderr)
        for ref, run in pending.items():
            ray.cancel(ref)
            outcomes[run] = Outcome(run, "interrupted", time.monotonic() - started[ref])
        # ray.cancel only asks: wait until the tasks have passed SIGTERM on and their runs have
        # checkpointed, before a Ray instance of ours shuts down (else a run could outlive it and
        # a rerun would put a second process on its logdir).
        with contextlib.suppress(Exception):
            ray.wait(list(pending), num_returns=len(pending), timeout=130)
    return [outcomes[run] for run in runs]


# --------------------------------------------------------------------------- command line


def summarise(outcomes: Sequence[Outcome], skipped: Sequence[Run]) -> int:
    counts = {status: [o for o in outcomes if o.status == status] for status in ("done", "failed", "interrupted")}
    retries = sum(o.retries for o in outcomes)
    print(
        f"\nsummary: {len(counts['done'])} done, {len(counts['failed'])} failed, {len(skipped)} skipped "
        f"(finished before)"
        + (f", {len(counts['interrupted'])} interrupted" if counts["interrupted"] else "")
        + (f", {retries} Ray {'retry' if retries == 1 else 'retries'}" if retries else "")
    )
    for outcome in outcomes:
        if outcome.retries:
            print(
                f"  retried: {outcome.run.name} ({outcome.retries}x after its worker died; resumed from its checkpoint)"
            )
    for outcome in counts["failed"]:
        print(f"  failed: {outcome.run.name} (exit {outcome.returncode}): {outcome.run.log_path}")
    for outcome in counts["interrupted"]:
        print(f"  interrupted: {outcome.run.name} (rerun to resume): {outcome.run.log_path}")
    if counts["interrupted"]:
        return 130
    return 1 if counts["failed"] else 0


def list_experiments(spec: Mapping[str, Any]) -> None:
    width = max(len(n) for n in experiment_names(spec))
    for name in experiment_names(spec):
        runs = expand(spec, name, pathlib.Path("runs"))
        about = spec["experiments"].get(name, {}).get("about", "")
        if name.endswith(SMALL) and name not in spec["experiments"]:
            about = "the same on CPU-sized blocks, 3 seeds"
        print(f"{name:<{width}}  {len(runs):>4} runs  {about}")


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiment", nargs="?", help="a name of experiments.yaml, or NAME_small (see --list)")
    parser.add_argument("--list", action="store_true", help="list the experiments and their run counts")
    parser.add_argument("--root", default="runs", help="runs live in ROOT/EXPERIMENT/TASK/METHOD/SEED (default runs)")
    parser.add_argument("--dry-run", action="store_true", help="print the runs and their commands; run nothing")
    parser.add_argument(
        "--collected",
        default=None,
        metavar="DIR",
        help="also skip runs whose done.json was copied to DIR/EXPERIMENT/TASK/METHOD/SEED "
        "(committed results, e.g. results/cpu/runs: a campaign resumed on a fresh machine)",
    )
    parser.add_argument("--backend", choices=("local", "ray"), default="local")
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local: runs at a time (default: the GPU count, else the CPU core count)",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="local: OMP_NUM_THREADS of each run (default: the runner's own OMP_NUM_THREADS "
        "when set, else cores // workers)",
    )
    parser.add_argument("--address", default=None, help="ray: the cluster address (default: start a local instance)")
    parser.add_argument("--cpus-per-run", type=float, default=1.0, help="ray: num_cpus per task (also its threads)")
    parser.add_argument(
        "--max-retries",
        type=int,
        default=3,
        help="ray: reruns of a run whose worker or node died (it resumes from its checkpoint)",
    )
    parser.add_argument(
        "--gpus-per-run",
        type=float,
        default=None,
        help="ray: num_gpus per task (default 1 when the cluster has GPUs, else 0)",
    )
    parser.add_argument("--steps", type=float, default=None, help="override every run's steps [frames]")
    parser.add_argument("--seeds", type=int, default=None, help="only the first K seeds")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override for every run (repeatable): --set train_ratio=64",
    )
    parser.add_argument(
        "--blocks",
        nargs="+",
        default=[],
        metavar="BLOCK",
        help="config blocks appended to every run's --configs (e.g. tiny)",
    )
    parser.add_argument("--methods", nargs="+", default=None, help="only these methods")
    parser.add_argument("--tasks", nargs="+", default=None, help="only these tasks")
    parser.add_argument("--experiments", default=str(EXPERIMENTS_PATH), help="the experiments file")
    args = parser.parse_args(argv)
    if not args.list and not args.experiment:
        parser.error("name an experiment (or --list)")
    if args.seeds is not None and args.seeds < 1:
        parser.error("--seeds must be at least 1")
    if args.workers is not None and args.workers < 1:
        parser.error("--workers must be at least 1")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        spec = load_experiments(pathlib.Path(args.experiments))
        if args.list:
            list_experiments(spec)
            return 0
        runs = expand(
            spec,
            args.experiment,
            pathlib.Path(args.root),
            steps=args.steps,
            seeds=args.seeds,
            sets=args.set,
            blocks=args.blocks,
            methods=args.methods,
            tasks=args.tasks,
        )
    except (ExperimentError, tools.ConfigError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if not runs:
        print(f"error: no runs in '{args.experiment}' match --methods/--tasks", file=sys.stderr)
        return 2
    collected = None if args.collected is None else pathlib.Path(args.collected)
    if collected is not None and not collected.is_dir():
        print(
            f"error: --collected {collected}: no such folder (it holds copied runs, e.g. results/cpu/runs)",
            file=sys.stderr,
        )
        return 2
    if args.dry_run:
        for run in runs:
            state = " [finished: skipped]" if is_finished(run, collected) else ""
            print(f"{run.name}{state}\n  {shlex.join(run.command(pathlib.Path(sys.executable).name))}")
        print(f"{len(runs)} runs")
        return 0
    skipped = [r for r in runs if is_finished(r, collected)]
    todo = [r for r in runs if r not in skipped]
    for run in skipped:
        where = run.logdir if is_finished(run) else collected_dir(run, collected)
        print(f"skip   {run.name} (finished: {where / tools.DONE_MARKER})")
    outcomes: list[Outcome] = []
    if todo:
        try:
            if args.backend == "ray":
                outcomes = run_ray(
                    todo,
                    args.address,
                    args.cpus_per_run,
                    args.gpus_per_run,
                    args.max_retries,
                    root=pathlib.Path(args.root).resolve(),
                )
            else:
                gpus = gpu_count()
                workers = min(args.workers or gpus or cpu_count(), len(todo))
                threads = args.threads or default_threads(workers)
                print(
                    f"{len(todo)} runs, {workers} at a time, {threads} thread(s) each"
                    + (f", {gpus} GPU(s)" if gpus else ""),
                    flush=True,
                )
                outcomes = run_local(todo, workers, threads, gpus)
        except ExperimentError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
    return summarise(outcomes, skipped)


if __name__ == "__main__":
    sys.exit(main())
