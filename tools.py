"""Small shared utilities: config loading and validation, metric logging, seeding, atomic saves.

No model code lives here.
"""

from __future__ import annotations

import contextlib
import difflib
import errno
import io
import json
import math
import os
import pathlib
import platform
import random
import re
import shutil
import sys
import time
from typing import Any, Iterable, Mapping

import numpy as np
import torch
from ruamel.yaml import YAML

CONFIG_PATH = pathlib.Path(__file__).resolve().parent / "configs.yaml"

# Keys whose default is null: the type a value must have when one is given.
NULLABLE_TYPES: dict[str, type] = {"logdir": str, "camera": int}


class ConfigError(ValueError):
    """A config problem the user can fix: unknown key, wrong type, unknown block."""


class RunError(RuntimeError):
    """A fault that stops a run, said in one line (a full disk, an env that fails every reset,
    repeated non-finite updates); the checkpoint on disk is the last good one."""


# --------------------------------------------------------------------------- config


class Config(Mapping):
    """Read-only nested mapping with attribute access (``config.actor.lr``)."""

    def __init__(self, data: Mapping[str, Any]):
        object.__setattr__(
            self, "_data", {k: Config(v) if isinstance(v, Mapping) else v for k, v in data.items()}
        )

    def __getattr__(self, name: str) -> Any:
        try:
            return self._data[name]
        except KeyError:
            raise AttributeError(f"config has no key '{name}'") from None

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("Config is read-only; set keys in configs.yaml or on the command line")

    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self):
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def to_dict(self) -> dict[str, Any]:
        return {k: v.to_dict() if isinstance(v, Config) else v for k, v in self._data.items()}

    def __repr__(self) -> str:
        return f"Config({self.to_dict()})"


def _yaml() -> YAML:
    yaml = YAML(typ="safe", pure=True)
    yaml.default_flow_style = False
    return yaml


def read_blocks(path: pathlib.Path = CONFIG_PATH) -> dict[str, dict[str, Any]]:
    with open(path) as f:
        return _yaml().load(f)


def _flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _closest(name: str, valid: Iterable[str]) -> str:
    valid = list(valid)
    close = difflib.get_close_matches(name, valid, n=3, cutoff=0.5)
    if not close:  # a nested key typed with a wrong parent: match on the last part
        leaf = name.rsplit(".", 1)[-1]
        close = [v for v in valid if v.rsplit(".", 1)[-1] == leaf][:3]
    return ", ".join(close) if close else "(none close; see configs.yaml)"


# Keys whose value is a word or a number (their ranges, in RANGES, say which).
WORD_OR_INT_KEYS = ("plan_precision", "cpu_precision")


def _check_type(key: str, value: Any, default: Any) -> Any:
    """Coerce ``value`` to the type of ``default`` or raise a ConfigError naming both."""
    if key in WORD_OR_INT_KEYS and isinstance(value, (str, int, float)) and not isinstance(value, bool):
        return int(value) if isinstance(value, float) and value.is_integer() else value
    if default is None:
        expected = NULLABLE_TYPES.get(key.rsplit(".", 1)[-1])
        if value is None or expected is None:
            return value
        default = expected()
    expected_type = type(default)
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif isinstance(default, str):
        if isinstance(value, str):
            return value
    elif isinstance(default, list):
        if isinstance(value, list):
            return value
        if isinstance(value, tuple):
            return list(value)
    elif isinstance(default, dict):
        if isinstance(value, dict):
            return value
    raise ConfigError(
        f"config key '{key}' got {value!r} ({type(value).__name__}); expected {expected_type.__name__}"
    )


def _parse_value(text: str) -> Any:
    """A command-line value as YAML would read it: ``3e-5`` -> float, ``True`` -> bool, ``[64, 64]``."""
    try:
        value = _yaml().load(io.StringIO(text))
    except Exception:
        return text
    return text if value is None and text not in ("null", "None", "~") else value


def _set_nested(data: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, leaf = dotted.split(".")
    for part in parents:
        data = data[part]
    data[leaf] = value


def _merge(base: dict[str, Any], override: Mapping[str, Any], valid: dict[str, Any], where: str, prefix=""):
    for key, value in override.items():
        name = f"{prefix}{key}"
        if name not in valid and not any(v.startswith(name + ".") for v in valid):
            raise ConfigError(f"unknown config key '{name}' in {where}; closest valid names: {_closest(name, valid)}")
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            _merge(base[key], value, valid, where, name + ".")
        else:
            base[key] = _check_type(name, value, valid.get(name, base.get(key)))


def load_config(names: Iterable[str] = (), overrides: Iterable[str] = (), path=CONFIG_PATH) -> Config:
    """Merge ``defaults``, then each named block in order, then ``--key value`` overrides.

    ``overrides`` is the remaining argv, e.g. ``["--actor.lr", "3e-5", "--steps", "2000"]``.
    Raises :class:`ConfigError` with one clear line on an unknown key, block or a wrong type.
    """
    blocks = read_blocks(path)
    config = json.loads(json.dumps(blocks["defaults"]))  # deep copy of plain data
    valid = _flatten(config)
    for name in names:
        if name not in blocks or name == "defaults":
            choices = [b for b in blocks if b != "defaults"]
            raise ConfigError(f"unknown config block '{name}'; closest: {_closest(name, choices)}")
        _merge(config, blocks[name], valid, f"block '{name}'")
    overrides = list(overrides)
    i = 0
    while i < len(overrides):
        flag = overrides[i]
        if not flag.startswith("--") or len(flag) < 3:
            raise ConfigError(f"expected '--key value' on the command line, got '{flag}'")
        key = flag[2:]
        if i + 1 >= len(overrides):
            raise ConfigError(f"config key '{key}' on the command line has no value")
        value = _parse_value(overrides[i + 1])
        if key not in valid:
            if isinstance(config.get(key), dict) and isinstance(value, dict):
                _merge(config[key], value, valid, "the command line", key + ".")
                i += 2
                continue
            raise ConfigError(f"unknown config key '{key}' on the command line; closest valid names: {_closest(key, valid)}")
        _set_nested(config, key, _check_type(key, value, valid[key]))
        i += 2
    check_ranges(config)
    return Config(config)


# --------------------------------------------------------------------------- value ranges


def _is_regex(value: Any) -> bool:
    try:
        re.compile(value)
    except (re.error, TypeError):
        return False
    return True


def _is_duration(value: Any) -> bool:
    try:
        parse_duration(value)
    except ValueError:
        return False
    return True


def _logdir_ok(value: Any) -> bool:
    return value is None or not pathlib.Path(value).expanduser().exists() or pathlib.Path(value).expanduser().is_dir()


DURATION_FORMS = "a duration such as 24h, 90m, 3600s, 1h30m, 1.5d or a number of seconds; null or 0 for none"
_ABOVE_0 = (lambda v: v > 0, "a number > 0")
_COUNT = (lambda v: v >= 1, "an integer >= 1")
_COUNT_0 = (lambda v: v >= 0, "an integer >= 0")
_RATE = (lambda v: 0.0 <= v <= 1.0, "a number in [0, 1]")
_REGEX = (_is_regex, "a regular expression that compiles (e.g. image|map, '.*', '$^' for none)")


def _one_of(*choices: str):
    return (lambda v: v in choices, f"one of {', '.join(choices)}")


_PRECISION = (lambda v: v in (16, 32), "16 (bfloat16 autocast) or 32 (fp32)")


# The allowed range of every key that has one (types are checked at merge, against `defaults`).
# Checked after defaults, blocks and the command line are merged; a failure is one line naming
# the key, the value and what is allowed. Components check only what spans keys (e.g. Plan2Explore's
# disag_offset < batch_length).
RANGES: dict[str, tuple[Any, str]] = {
    # run and schedule [frames or steps]
    "steps": _ABOVE_0, "eval_every": _ABOVE_0, "log_every": _ABOVE_0, "checkpoint_every": _ABOVE_0,
    "video_every": (lambda v: v >= 0, "a number >= 0 (0 = off)"), "video_batch": _COUNT,
    "eval_episode_num": _COUNT, "expl_until": (lambda v: v >= 0, "a number >= 0 (0 = always)"),
    "time_budget": (_is_duration, DURATION_FORMS), "precision": _PRECISION,
    "cpu_precision": (lambda v: v in ("auto", 16, 32),
                      "auto (bf16 where the CPU has it natively and a timed update is faster), 16 (bfloat16 autocast) or 32 (fp32)"),
    "logdir": (_logdir_ok, "a directory, or a path that does not exist yet (a run's own logdir resumes)"),
    # environment
    "action_repeat": _COUNT, "time_limit": _ABOVE_0, "prefill": _COUNT_0,
    "size": (lambda v: len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in v),
             "two positive integers [height, width]"),
    # world model
    "dyn_hidden": _COUNT, "dyn_deter": _COUNT, "dyn_stoch": _COUNT, "dyn_discrete": _COUNT_0, "dyn_rec_depth": _COUNT,
    "units": _COUNT, "unimix_ratio": _RATE, "kl_free": (lambda v: v >= 0, "a number >= 0"),
    "dyn_scale": (lambda v: v >= 0, "a number >= 0"), "rep_scale": (lambda v: v >= 0, "a number >= 0"),
    "encoder.cnn_keys": _REGEX, "encoder.mlp_keys": _REGEX, "decoder.cnn_keys": _REGEX, "decoder.mlp_keys": _REGEX,
    "encoder.cnn_depth": _COUNT, "decoder.cnn_depth": _COUNT, "encoder.minres": _COUNT, "decoder.minres": _COUNT,
    "encoder.mlp_layers": _COUNT_0, "decoder.mlp_layers": _COUNT_0,
    "encoder.mlp_units": _COUNT, "decoder.mlp_units": _COUNT,
    "initial": _one_of("learned", "zeros"),
    # training
    "batch_size": _COUNT, "batch_length": (lambda v: v >= 2, "an integer >= 2"), "train_ratio": _ABOVE_0,
    "pretrain": _COUNT_0, "max_nonfinite_updates": _COUNT, "model_lr": _ABOVE_0, "dataset_size": _COUNT, "grad_clip": _ABOVE_0,
    # actor-critic
    "discount": _RATE, "discount_lambda": _RATE, "imag_horizon": (lambda v: v >= 2, "an integer >= 2"),
    "imag_gradient": _one_of("dynamics", "reinforce", "both"), "imag_gradient_mix": _RATE,
    "actor.unimix_ratio": _RATE, "critic.lr": _ABOVE_0,
    # 0 freezes the actor at its initial weights (Adam moves nothing): the learning test's control
    "actor.lr": (lambda v: v >= 0, "a number >= 0 (0 = the actor never learns)"),
    "actor.dist": _one_of("normal", "onehot"), "critic.slow_target_fraction": _RATE,
    "critic.slow_target_update": _COUNT,
    # exploration
    "expl_behavior": _one_of("greedy", "random", "plan2explore"),
    "disag_target": _one_of("stoch", "deter", "embed", "feat"), "disag_models": (lambda v: v >= 2, "an integer >= 2"),
    "disag_offset": _COUNT_0, "disag_layers": _COUNT_0, "disag_units": _COUNT,
    # planner
    "plan_max_horizon": _COUNT, "plan_choices": _COUNT, "plan_entropy_source": _one_of("prior", "head", "disagreement"),
    "plan_novelty_weight": (lambda v: v >= 0, "a number >= 0 (0 = no novelty term)"), "plan_precision": (lambda v: v in ("auto", 16, 32),
                                              "auto (bf16 where native and faster), 16 (bfloat16 autocast) or 32 (fp32)"),
    "meta_action_quant": (lambda v: v >= 2, "an integer >= 2"), "seq_length": _COUNT, "num_cells": _COUNT,
    "lr": _ABOVE_0, "buffer_size": _COUNT, "buffer_minimum": _COUNT_0, "plan_train_every": _COUNT,
    "plan_update_size": _COUNT_0, "num_epochs": _COUNT, "sub_batch_size": _COUNT, "clip_epsilon": _ABOVE_0,
    "gamma": _RATE, "lmbda": _RATE, "entropy_eps": (lambda v: v >= 0, "a number >= 0"),
    # the model-free PPO baseline (scripts/ppo.py)
    "ppo.rollout_length": _COUNT, "ppo.epochs": _COUNT, "ppo.minibatch_size": _COUNT,
    "ppo.value_loss": _one_of("mse", "smooth_l1"), "ppo.gamma": _RATE, "ppo.lmbda": _RATE,
    "ppo.mlp_layers": _COUNT, "ppo.mlp_units": _COUNT, "ppo.cnn_depth": _COUNT, "ppo.cnn_units": _COUNT,
}


def check_ranges(config: Mapping[str, Any]) -> None:
    """Raise :class:`ConfigError` for the first key of :data:`RANGES` whose value is out of range."""
    flat = _flatten(config)
    for key, (allowed, description) in RANGES.items():
        if key in flat and not (flat[key] is None and key in ("logdir", "time_budget")) and not allowed(flat[key]):
            raise ConfigError(f"config key '{key}' got {flat[key]!r}; allowed: {description}")


_DURATION_UNITS = {"s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0}
_NUMBER = r"(?:\d+(?:\.\d*)?|\.\d+)"


def parse_duration(value: Any) -> float | None:
    """A wall-clock budget -> seconds, or None for no budget.

    ``"24h"`` -> 86400.0, ``"90m"`` -> 5400.0, ``"1h30m"`` -> 5400.0, ``"3600s"``, ``"3600"`` and
    ``3600`` -> 3600.0; ``None``, ``0``, ``"0"``, ``"null"``, ``"none"`` and ``""`` -> None.
    Anything else (a negative number, an unknown unit, a bool) raises ValueError naming the forms.
    """
    bad = ValueError(f"expected {DURATION_FORMS}")
    if value is None:
        return None
    if isinstance(value, bool):
        raise bad
    if isinstance(value, (int, float)):
        seconds = float(value)
    elif isinstance(value, str):
        text = re.sub(r"\s+", "", value).lower()
        if text in ("", "null", "none", "~"):
            return None
        if re.fullmatch(_NUMBER, text):
            seconds = float(text)
        elif re.fullmatch(rf"(?:{_NUMBER}[smhd])+", text):
            seconds = sum(float(n) * _DURATION_UNITS[u] for n, u in re.findall(rf"({_NUMBER})([smhd])", text))
        else:
            raise bad
    else:
        raise bad
    if not math.isfinite(seconds) or seconds < 0:
        raise bad
    return seconds or None


def save_config(config: Config, path: pathlib.Path) -> None:
    buffer = io.StringIO()
    _yaml().dump(config.to_dict(), buffer)
    atomic_write_bytes(path, buffer.getvalue().encode())


# --------------------------------------------------------------------------- files


def atomic_write_bytes(path: pathlib.Path, data: bytes, keep_previous: pathlib.Path | None = None) -> None:
    """Write to a temp file in the same folder, fsync, then rename over ``path``. A failed write
    (a full disk: ``OSError`` ENOSPC) removes its temp file and leaves ``path`` as it was.
    ``keep_previous``: the old ``path`` is kept there (hard-linked, then renamed into place, so
    that ``path`` exists at every moment)."""
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    if keep_previous is not None and path.exists():
        # Link the old file to a temp name and rename that over keep_previous, so that `path`
        # exists at every moment (a kill between two renames would leave no `path`).
        link = keep_previous.with_name(f".{keep_previous.name}.tmp{os.getpid()}")
        with contextlib.suppress(FileNotFoundError):
            link.unlink()
        try:
            os.link(path, link)
        except OSError:   # a filesystem without hard links
            shutil.copy2(path, link)
        os.replace(link, keep_previous)
    os.replace(tmp, path)


def remove_stale_temp_files(directory: pathlib.Path) -> int:
    """Delete the temp files of :func:`atomic_write_bytes` left in ``directory`` by processes that
    are gone (killed mid-write) -> how many."""
    removed = 0
    for tmp in pathlib.Path(directory).glob(".*.tmp*"):
        pid = tmp.name.rsplit(".tmp", 1)[-1]
        if pid.isdigit() and int(pid) != os.getpid() and not _process_alive(int(pid)):
            with contextlib.suppress(OSError):
                tmp.unlink()
                removed += 1
    return removed


def atomic_torch_save(obj: Any, path: pathlib.Path, keep_previous: pathlib.Path | None = None) -> None:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    atomic_write_bytes(path, buffer.getvalue(), keep_previous)


def is_disk_full(error: BaseException) -> bool:
    return isinstance(error, OSError) and error.errno == errno.ENOSPC


class LogdirLock:
    """``logdir/lock`` holds the pid of the process that runs there: a second process is refused
    in one line; a lock whose process is gone (killed) is taken over."""

    def __init__(self, logdir: pathlib.Path):
        self.path = pathlib.Path(logdir) / "lock"
        self._held = False

    def acquire(self, wait: float = 0.0) -> None:
        """Take the lock; a live holder is waited for up to ``wait`` seconds (a runner's retry may
        start while the run it replaces still checkpoints on its way out), then refused."""
        deadline, told = time.monotonic() + wait, False
        attempts = 0
        while attempts < 2:
            attempts += 1
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                try:
                    pid = int(self.path.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and pid != os.getpid() and _process_alive(pid):
                    if time.monotonic() < deadline:
                        if not told:
                            print(f"waiting up to {wait:.0f} s for process {pid} to leave {self.path.parent}",
                                  file=sys.stderr, flush=True)
                            told = True
                        time.sleep(0.5)
                        attempts = 0
                        continue
                    raise ConfigError(f"{self.path.parent} is in use by process {pid} (its lock file {self.path}); "
                                      f"stop it first, or use another --logdir") from None
                with contextlib.suppress(FileNotFoundError):
                    self.path.unlink()   # left by a process that is gone: take it over
                continue
            with os.fdopen(fd, "w") as f:
                f.write(f"{os.getpid()}\n")
            self._held = True
            return
        raise ConfigError(f"cannot take the lock {self.path}; another process keeps creating it")

    def release(self) -> None:
        if self._held:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
            self._held = False


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# A finished run's logdir holds this file, written after its final checkpoint: ``{"frames": ...,
# "elapsed_s": ..., "reason": "steps" | "time_budget", ...}``. scripts/run_experiments.py skips a run
# whose marker shows it reached the steps (or spent the time budget) it is asked for.
DONE_MARKER = "done.json"


def write_done_marker(logdir: pathlib.Path, **info: Any) -> None:
    atomic_write_bytes(pathlib.Path(logdir) / DONE_MARKER, (json.dumps(info, sort_keys=True) + "\n").encode())


def read_done_marker(logdir: pathlib.Path) -> dict[str, Any] | None:
    """The marker's contents, or None when the run has not finished (or the file is unreadable)."""
    try:
        info = json.loads((pathlib.Path(logdir) / DONE_MARKER).read_text())
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


# Each start of a run appends one line to this file in its logdir: the machine its wall-clock figures
# come from. The VMs here differ by up to 4x under one CPU name, and runs resume across them, so a
# time per frame means something only beside the matmul rate and the boot it was measured on.
MACHINE_RECORD = "machine.jsonl"
_ISA_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16")


def _synchronize(device: torch.device) -> None:
    """Wait for ``device``'s queued work (a no-op on the CPU, whose ops return when done)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    elif device.type == "mps":
        torch.mps.synchronize()


def _best_seconds(op, device: torch.device, repeats: int) -> float:
    """The fastest of ``repeats`` timed calls of ``op`` after one untimed warm-up."""
    op()
    _synchronize(device)
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        op()
        _synchronize(device)
        seconds.append(time.perf_counter() - start)
    return min(seconds)


def matmul_gflops(device: torch.device, size: int = 1024, repeats: int = 3) -> float:
    """The best of ``repeats`` fp32 ``size x size`` matrix products, in GFLOP/s, at this process's thread
    count (~0.1 s at 1024 on one core here; scripts/bench_update.py's 2048 figure is the floor's)."""
    generator = torch.Generator(device).manual_seed(0)   # its own: a run's random stream stays as seeded
    a, b = (torch.randn(size, size, generator=generator, device=device) for _ in range(2))
    return 2 * size**3 / _best_seconds(lambda: a @ b, device, repeats) / 1e9


def copy_gbs(device: torch.device, megabytes: int = 32, repeats: int = 3) -> float:
    """The best of ``repeats`` copies of a ``megabytes`` fp32 tensor, in GB/s read plus written (64 MB
    of traffic: more than a core's caches here): the speed of the elementwise, memory-bound part of an
    update, which the matmul rate does not show (small models' updates are half elementwise)."""
    source = torch.ones(megabytes * 2**20 // 4, device=device)
    target = torch.empty_like(source)   # the warm-up copy faults its pages in
    return 2 * source.numel() * 4 / _best_seconds(lambda: target.copy_(source), device, repeats) / 1e9


def machine_record(device: torch.device) -> dict[str, Any]:
    """This machine as a run's wall time depends on it: CPU model, vector extensions, cores, threads,
    torch, the boot (runs with the same ``boot_id`` ran on one VM between two reboots), the fp32
    matmul rate now (:func:`matmul_gflops`) and the memory bandwidth (:func:`copy_gbs`)."""
    def read(path: str) -> str:
        try:
            return pathlib.Path(path).read_text()
        except OSError:
            return ""

    cpuinfo = read("/proc/cpuinfo")
    model = re.search(r"^model name\s*:\s*(.+)$", cpuinfo, re.M)   # x86 Linux; others: platform's name
    flags = re.search(r"^(?:flags|Features)\s*:\s*(.+)$", cpuinfo, re.M)
    flags = set(flags.group(1).split()) if flags else set()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    record = {"time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "boot_id": read(
                  "/proc/sys/kernel/random/boot_id").strip() or None,
              "cpu": model.group(1).strip() if model else (platform.processor() or platform.machine() or None),
              "isa": [f for f in _ISA_FLAGS if f in flags],
              "cores": cores, "threads": torch.get_num_threads(), "torch": torch.__version__,
              "device": str(device), "matmul_gflops": round(matmul_gflops(device), 2),
              "copy_gbs": round(copy_gbs(device), 2)}
    if device.type == "cuda":
        record["gpu"] = torch.cuda.get_device_name(device)
    return record


def append_machine_record(logdir: pathlib.Path, device: torch.device, **info: Any) -> dict[str, Any]:
    """Append :func:`machine_record` (with ``info``, e.g. the step this start resumes at) to the
    logdir's :data:`MACHINE_RECORD`; returns the record."""
    record = {**machine_record(device), **info}
    path = pathlib.Path(logdir) / MACHINE_RECORD
    line = (json.dumps(record, sort_keys=True) + "\n").encode()
    with open(path, "a+b") as f:
        if f.seek(0, os.SEEK_END) > 0:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":   # the last line was cut short by a kill: start a line of our own
                line = b"\n" + line
        f.write(line)
    return record


def read_machine_records(logdir: pathlib.Path) -> list[dict[str, Any]]:
    """The logdir's machine records, oldest first ([] when it has none: runs from before the file)."""
    path = pathlib.Path(logdir) / MACHINE_RECORD
    if not path.exists():
        return []
    records = []
    for line in path.read_bytes().splitlines():
        with contextlib.suppress(ValueError):   # a line a kill cut short (UnicodeDecodeError is one too)
            records.append(json.loads(line.decode()))
    return [r for r in records if isinstance(r, dict)]


# --------------------------------------------------------------------------- seeding, devices


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


# cuBLAS is deterministic only with a fixed workspace; PyTorch raises at the first CUDA matmul
# under use_deterministic_algorithms without it (dreamerv3-torch sets the same value).
CUBLAS_WORKSPACE = ":4096:8"


def set_deterministic(enabled: bool) -> None:
    """``torch.use_deterministic_algorithms(enabled)``; when enabled also ``CUBLAS_WORKSPACE_CONFIG``
    (kept if the user set it), which cuBLAS reads at its first call: call this before any CUDA work."""
    if enabled:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", CUBLAS_WORKSPACE)
    torch.use_deterministic_algorithms(enabled)


def rng_state() -> dict[str, Any]:
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None}


def set_rng_state(state: Mapping[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if state.get("cuda") is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA when present, else CPU. On CPU, flush denormals (60x faster small GRUs) and
    keep freed memory in the process (:func:`keep_freed_memory`)."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device '{name}' requested but CUDA is not available; use --device cpu or auto")
    if device.type == "cpu":
        torch.set_flush_denormal(True)
        keep_freed_memory()
    return device


def keep_freed_memory() -> bool:
    """glibc malloc: serve every allocation from the heap and never give freed memory back.

    By default glibc maps each allocation above its mmap threshold (128 KB, rising to at most 32 MB:
    most activations of an update are larger) with its own mmap and unmaps it on free, so every
    update faults its working set in again. Six dmc_vision updates at the reference's sizes on the
    2-core box: 3.5 million page faults and 23% of the CPU time in the kernel; with mmap and
    trimming off, 1.35 million (mostly the first touch of the peak) and a median update 25% shorter
    (7.9-8.4 -> 5.8-6.5 s, two threads). The role jemalloc or tcmalloc play in PyTorch's CPU tuning
    guides, without a preloaded library. The process keeps its peak memory until it exits.
    Returns False where there is no glibc ``mallopt``."""
    import ctypes
    import ctypes.util

    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_max = -1, -4          # <malloc.h>; a threshold of -1 disables trimming
    return bool(mallopt(m_mmap_max, 0)) and bool(mallopt(m_trim_threshold, -1))


PARENT_PID_ENV = "ETV_DIE_WITH_PARENT"   # set by scripts/run_experiments.py to its own pid


def die_with_parent(environ: Mapping[str, str] = os.environ) -> bool:
    """When a runner launched this process (``ETV_DIE_WITH_PARENT`` = the runner's pid), ask Linux
    to send it SIGTERM when that runner dies, even by SIGKILL (``prctl(PR_SET_PDEATHSIG)``): the
    run then checkpoints and exits as on any SIGTERM, instead of training on as an orphan that
    holds its logdir's lock against the rerun. If the runner is already gone (it died between
    the fork and this call), exit at once. Returns whether the death signal is armed (False off
    Linux or without the variable)."""
    expected = environ.get(PARENT_PID_ENV)
    if not expected or not sys.platform.startswith("linux"):
        return False
    import ctypes
    import signal as _signal

    pr_set_pdeathsig = 1   # <linux/prctl.h>
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(pr_set_pdeathsig, int(_signal.SIGTERM), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    if str(os.getppid()) != expected:
        print(f"the runner (pid {expected}) that launched this run is gone; exiting", file=sys.stderr)
        raise SystemExit(1)
    return True


def resident_memory_bytes() -> int:
    """The process's resident set size now (Linux ``/proc/self/status`` VmRSS); elsewhere its
    peak (``getrusage``), which is what the platform offers."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    import resource
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak) * (1 if sys.platform == "darwin" else 1024)


class MemoryWatch:
    """Warns once, in one line, when the resident memory passes ``factor`` x its size at the first
    reading after prefill (``factor`` <= 0: never). The replay grows by design, so its bytes are
    added to the baseline: the warning is about memory the replay does not explain."""

    def __init__(self, factor: float):
        self.factor = float(factor)
        self.baseline: tuple[int, int] | None = None   # (rss, replay bytes) at the first reading
        self.warned = False

    def check(self, rss: int, replay_bytes: int, step: int) -> str | None:
        if self.factor <= 0 or self.warned:
            return None
        if self.baseline is None:
            self.baseline = (rss, replay_bytes)
            return None
        limit = self.factor * self.baseline[0] + max(0, replay_bytes - self.baseline[1])
        if rss > limit:
            self.warned = True
            return (f"warning: resident memory {rss / 2**30:.2f} GiB at step {step} is over {self.factor:g}x its "
                    f"{self.baseline[0] / 2**30:.2f} GiB after prefill (plus the replay's growth, "
                    f"{(replay_bytes - self.baseline[1]) / 2**30:.2f} GiB): a leak? memory_rss_gib in metrics.jsonl "
                    f"has the curve (memory_warn_factor sets the bar)")
        return None


# --------------------------------------------------------------------------- metrics


class MetricAccumulator:
    """Sums tensor metrics on their device; one host sync per :meth:`means` call."""

    def __init__(self):
        self._sums: dict[str, torch.Tensor] = {}
        self._counts: dict[str, int] = {}

    def add(self, metrics: Mapping[str, torch.Tensor | float]) -> None:
        for name, value in metrics.items():
            value = value.detach().float() if torch.is_tensor(value) else torch.tensor(float(value))
            if name in self._sums:
                self._sums[name] = self._sums[name] + value
                self._counts[name] += 1
            else:
                self._sums[name], self._counts[name] = value, 1

    def means(self) -> dict[str, float]:
        if not self._sums:
            return {}
        names = list(self._sums)
        values = torch.stack([self._sums[n].to("cpu") / self._counts[n] for n in names]).tolist()
        self._sums.clear()
        self._counts.clear()
        return dict(zip(names, values))


def encode_gif(frames: np.ndarray, fps: float = 10.0) -> bytes:
    """``uint8 [T, H, W, 3]`` -> an animated GIF (looping), encoded with Pillow.

    TensorBoard shows a GIF in an image summary as a video; this is what ``SummaryWriter.add_video``
    does, without its moviepy dependency (whose 2.x releases dropped the ``moviepy.editor`` module
    that add_video imports, so add_video logs nothing there)."""
    from PIL import Image

    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3 or not len(frames):
        raise ValueError(f"encode_gif needs uint8 frames [T, H, W, 3], got {frames.dtype} {frames.shape}")
    # A palette per frame by fast octree, no dithering: ~6x faster than Pillow's default median cut
    # with dithering, and flat regions stay flat, so the GIF compresses ~3x better.
    images = [Image.fromarray(frame).quantize(256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
              for frame in frames]
    buffer = io.BytesIO()
    images[0].save(buffer, format="GIF", save_all=True, append_images=images[1:], loop=0,
                   duration=max(20, int(round(1000.0 / fps))), optimize=False)
    return buffer.getvalue()


class Logger:
    """Scalars to TensorBoard and, identical, to ``metrics.jsonl`` (one object per line with ``step``).
    :meth:`video` and :meth:`image` go to TensorBoard only (the jsonl stays scalars-only)."""

    def __init__(self, logdir: pathlib.Path, purge_step: int | None = None):
        from torch.utils.tensorboard import SummaryWriter

        self._logdir = pathlib.Path(logdir)
        # purge_step: on resume, TensorBoard hides events a crashed run wrote past the checkpoint.
        self._writer = SummaryWriter(str(self._logdir), max_queue=1000, purge_step=purge_step)
        self._jsonl = open(self._logdir / "metrics.jsonl", "a")

    def write(self, step: int, scalars: Mapping[str, float]) -> None:
        if not scalars:
            return
        clean = {k: float(v) for k, v in scalars.items()}
        for name, value in clean.items():
            self._writer.add_scalar(name, value, step)
        self._jsonl.write(json.dumps({"step": int(step), **clean}) + "\n")
        self._jsonl.flush()

    def video(self, tag: str, frames: np.ndarray, step: int, fps: float = 10.0) -> None:
        """``uint8 [T, H, W, 3]`` as an animated GIF image summary (TensorBoard's Images tab plays it)."""
        from tensorboard.compat.proto.summary_pb2 import Summary

        frames = np.asarray(frames)
        image = Summary.Image(height=frames.shape[1], width=frames.shape[2], colorspace=frames.shape[3],
                              encoded_image_string=encode_gif(frames, fps))
        self._writer._get_file_writer().add_summary(Summary(value=[Summary.Value(tag=tag, image=image)]), int(step))

    def image(self, tag: str, image: np.ndarray, step: int) -> None:
        """``uint8 [H, W, 3]`` as a PNG image summary."""
        self._writer.add_image(tag, np.asarray(image), int(step), dataformats="HWC")

    def flush(self) -> None:
        self._writer.flush()
        self._jsonl.flush()

    def close(self) -> None:
        self._writer.close()
        self._jsonl.close()


class Timer:
    """Wall-clock rate of a counter between two reads (steps/s, updates/s)."""

    def __init__(self):
        self._last_time = time.perf_counter()
        self._last_count = 0

    def rate(self, count: int) -> float:
        now = time.perf_counter()
        rate = (count - self._last_count) / max(now - self._last_time, 1e-9)
        self._last_time, self._last_count = now, count
        return rate


def format_duration(seconds: float) -> str:
    """``93784 -> '1d 2h 3m'``, ``3725 -> '1h 2m'``, ``75 -> '1m 15s'``."""
    seconds = int(round(seconds))
    days, rest = divmod(seconds, 86400)
    hours, rest = divmod(rest, 3600)
    minutes, secs = divmod(rest, 60)
    if days:
        return f"{days}d {hours}h {minutes}m"
    if hours:
        return f"{hours}h {minutes}m"
    return f"{minutes}m {secs}s" if minutes else f"{secs}s"


class RunEta:
    """The time a run still needs, from what its parts cost on this machine.

    A training run is ``steps`` env steps (acting, planning, stepping the env) and
    ``updates_per_step`` updates per step after prefill (``train_ratio``), plus the ``pretrain``
    updates. Each part's cost is its mean measured so far in this process: policy steps only
    (prefill's random steps are much cheaper) and updates, each without the first ``warmup`` of the
    process (the first update allocates its working set, the first planning call its buffers: each costs
    several times a later one). Until both have been measured the ETA is unknown
    (None), never an extrapolation of random-policy speed.
    """

    def __init__(self, total_steps: int, prefill: int, updates_per_step: float, pretrain: int, warmup: int = 1,
                 budget: float = math.inf):
        self.budget = float(budget)   # training seconds the run may spend in all (time_budget; inf: none)
        self.total_steps, self.prefill = int(total_steps), int(prefill)
        self.updates_per_step, self.pretrain = float(updates_per_step), int(pretrain)
        self.warmup = int(warmup)
        self.step_seconds = self.update_seconds = 0.0   # summed measured costs, after the warm-up
        self.steps_measured = self.updates_measured = 0
        self._steps_seen = self._updates_seen = 0

    def add_step(self, seconds: float) -> None:
        """One policy step's acting and env time (not its updates)."""
        self._steps_seen += 1
        if self._steps_seen > self.warmup:
            self.step_seconds += seconds
            self.steps_measured += 1

    def add_update(self, seconds: float) -> None:
        self._updates_seen += 1
        if self._updates_seen > self.warmup:
            self.update_seconds += seconds
            self.updates_measured += 1

    def known(self, min_updates: int = 1, min_steps: int = 1) -> bool:
        return self.updates_measured >= min_updates and self.steps_measured >= min_steps

    def per_step(self) -> float:
        return self.step_seconds / max(self.steps_measured, 1)

    def per_update(self) -> float:
        return self.update_seconds / max(self.updates_measured, 1)

    def updates_left(self, step: int, pretrain_done: int) -> float:
        return (max(self.total_steps - max(step, self.prefill), 0) * self.updates_per_step
                + max(self.pretrain - pretrain_done, 0))

    def remaining(self, step: int, pretrain_done: int) -> float | None:
        """Seconds still needed after policy step ``step``, or None before the costs are measured."""
        if not self.known():
            return None
        steps_left = max(self.total_steps - step, 0)
        return steps_left * self.per_step() + self.updates_left(step, pretrain_done) * self.per_update()

    def whole_run(self) -> float:
        """Seconds for the whole run from step 0 at the measured costs (prefill at the policy-step cost:
        an upper bound on its part, which is small)."""
        return self.total_steps * self.per_step() + self.updates_left(0, 0) * self.per_update()

    def steps_in(self, seconds: float, step: int, pretrain_done: int) -> int:
        """The policy step a run at ``step`` reaches in ``seconds`` more at the measured costs."""
        pretrain_left = max(self.pretrain - pretrain_done, 0) * self.per_update()
        per_step = self.per_step() + (self.updates_per_step * self.per_update() if step >= self.prefill else 0.0)
        if seconds <= pretrain_left or per_step <= 0:
            return step
        return min(self.total_steps, step + int((seconds - pretrain_left) / max(per_step, 1e-12)))

    def summary(self, device_type: str, step: int = 0, pretrain_done: int = 0, elapsed: float = 0.0) -> str:
        """The one line printed after the first updates; with a budget, which end comes first."""
        total = self.whole_run()
        line = (f"estimated wall time of the whole run on this machine: {format_duration(total)} "
                f"({self.updates_left(0, 0):,.0f} updates at {self.per_update():.2f} s, {self.total_steps:,} env "
                f"steps at {1000 * self.per_step():.0f} ms; measured over {self.updates_measured} updates and "
                f"{self.steps_measured} steps)")
        if self.budget < total:
            reach = self.steps_in(self.budget - elapsed, step, pretrain_done)
            line += (f"; the time budget ({format_duration(self.budget)}) ends it first, at about step "
                     f"{reach:,} of {self.total_steps:,}")
        elif device_type == "cpu" and total > 6 * 3600:
            line += ("; on a CPU, a GPU (device auto) or a CPU-sized block (maze_small, cpu_bench) is the way to a "
                     "shorter run, or set time_budget")
        return line

    def postfix(self, step: int, pretrain_done: int, elapsed: float = 0.0) -> str:
        """``ETA ...`` for the progress bar: the steps' end or, when it comes first, the budget's."""
        left = self.remaining(step, pretrain_done)
        if left is None:
            return "ETA unknown until the first updates"
        budget_left = self.budget - elapsed
        if budget_left < left:
            return f"ETA {format_duration(max(budget_left, 0.0))} (time budget; ~step {self.steps_in(budget_left, step, pretrain_done):,})"
        return f"ETA {format_duration(left)}"


def progress_bar(total: int, initial: int):
    """Steps and steps/s on the terminal (one line; updated at most once a second). The ETA is in
    the postfix (:class:`RunEta`): tqdm's own extrapolates the current rate, which during prefill is
    the random policy's."""
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True, mininterval=1.0, smoothing=0.05,
                bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}, {rate_fmt}{postfix}]")
