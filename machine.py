"""The machine and the process a run trains in: the device (:func:`resolve_device`), seeds,
determinism and RNG state (:func:`set_seed`, :func:`set_deterministic`, :func:`rng_state`,
:func:`set_rng_state`), the machine record each start of a run appends to its logdir
(:func:`machine_record`, :func:`matmul_gflops`, :func:`copy_gbs`, :data:`MACHINE_RECORD`), the
process's memory (:func:`keep_freed_memory`, :func:`resident_memory_bytes`, :class:`MemoryWatch`)
and its tie to the runner that launched it (:func:`die_with_parent`, :data:`PARENT_PID_ENV`).
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import platform
import random
import re
import sys
import time
from typing import Any, Mapping

import numpy as np
import torch

import configuration

# --------------------------------------------------------------------------- the machine record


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
    generator = torch.Generator(device).manual_seed(0)  # its own: a run's random stream stays as seeded
    a, b = (torch.randn(size, size, generator=generator, device=device) for _ in range(2))
    return 2 * size**3 / _best_seconds(lambda: a @ b, device, repeats) / 1e9


def copy_gbs(device: torch.device, megabytes: int = 32, repeats: int = 3) -> float:
    """The best of ``repeats`` copies of a ``megabytes`` fp32 tensor, in GB/s read plus written (64 MB
    of traffic: more than a core's caches here): the speed of the elementwise, memory-bound part of an
    update, which the matmul rate does not show (small models' updates are half elementwise)."""
    source = torch.ones(megabytes * 2**20 // 4, device=device)
    target = torch.empty_like(source)  # the warm-up copy faults its pages in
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
    model = re.search(r"^model name\s*:\s*(.+)$", cpuinfo, re.M)  # x86 Linux; others: platform's name
    flags = re.search(r"^(?:flags|Features)\s*:\s*(.+)$", cpuinfo, re.M)
    flags = set(flags.group(1).split()) if flags else set()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    record = {
        "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "boot_id": read("/proc/sys/kernel/random/boot_id").strip() or None,
        "cpu": model.group(1).strip() if model else (platform.processor() or platform.machine() or None),
        "isa": [f for f in _ISA_FLAGS if f in flags],
        "cores": cores,
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "device": str(device),
        "matmul_gflops": round(matmul_gflops(device), 2),
        "copy_gbs": round(copy_gbs(device), 2),
    }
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
            if f.read(1) != b"\n":  # the last line was cut short by a kill: start a line of our own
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
        with contextlib.suppress(ValueError):  # a line a kill cut short (UnicodeDecodeError is one too)
            records.append(json.loads(line.decode()))
    return [r for r in records if isinstance(r, dict)]


# --------------------------------------------------------------------------- seeding, devices, memory, the process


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
    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
    }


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
        raise configuration.ConfigError(
            f"device '{name}' requested but CUDA is not available; use --device cpu or auto"
        )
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
    m_trim_threshold, m_mmap_max = -1, -4  # <malloc.h>; a threshold of -1 disables trimming
    return bool(mallopt(m_mmap_max, 0)) and bool(mallopt(m_trim_threshold, -1))


PARENT_PID_ENV = "ETV_DIE_WITH_PARENT"  # set by scripts/run_experiments.py to its own pid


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

    pr_set_pdeathsig = 1  # <linux/prctl.h>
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


def _status_bytes(field: str) -> int | None:
    """A ``kB`` field of Linux ``/proc/self/status`` (e.g. ``VmRSS``) in bytes; None elsewhere."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _maxrss_bytes() -> int:
    """``getrusage``'s ``ru_maxrss`` in bytes (kB on Linux, bytes on macOS)."""
    import resource

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak) * (1 if sys.platform == "darwin" else 1024)


def resident_memory_bytes() -> int:
    """The process's resident set size now (Linux ``/proc/self/status`` VmRSS); elsewhere its
    peak (``getrusage``), which is what the platform offers."""
    rss = _status_bytes("VmRSS")
    return rss if rss is not None else _maxrss_bytes()


def peak_resident_bytes() -> int:
    """The process's peak resident set size so far: Linux ``/proc/self/status`` VmHWM, the high-water
    mark of this program's memory (``getrusage``'s ``ru_maxrss`` is not: a child starts with its
    parent's, so a run launched from a large process would show no rise); elsewhere ``ru_maxrss``."""
    peak = _status_bytes("VmHWM")
    return peak if peak is not None else _maxrss_bytes()


class PeakByPhase:
    """Which phase of the training loop raises the process's peak resident memory.

    ``mark(phase)`` after each phase credits the rise of the peak since the previous mark to that
    phase. Under ``machine.keep_freed_memory`` (the CPU default) freed memory stays with the
    process, so its resident memory is its high-water mark and these rises add up to its growth:
    the replay's ring filling (its pages are first touched when a step is stored) shows under the
    phase that stores steps, an update's or an evaluation's transient peak under its own.
    ``metrics()`` -> ``memory_peak_rise_mib_<phase>``: MiB since this process started (a resumed
    run counts afresh). One ``pread`` of ``/proc/self/status`` a mark: ~11 us, ~90 us for the loop's
    eight marks a step (2-core AMD EPYC, 2026-12-21)."""

    def __init__(self):
        try:  # kept open: a pread of it is ~11 us against ~34 us for an open, read and close
            self._status = os.open("/proc/self/status", os.O_RDONLY)
        except OSError:
            self._status = None
        self.last = self.peak()
        self.rise: dict[str, int] = {}

    def __del__(self):
        if getattr(self, "_status", None) is not None:
            os.close(self._status)
            self._status = None

    def peak(self) -> int:
        """:func:`peak_resident_bytes`, from the kept file where there is one."""
        if self._status is not None:
            status = os.pread(self._status, 8192, 0)
            start = status.find(b"VmHWM:")
            if start >= 0:
                return int(status[start + 6 : status.index(b"\n", start)].split()[0]) * 1024
        return peak_resident_bytes()

    def mark(self, phase: str) -> None:
        peak = self.peak()
        if peak > self.last:
            self.rise[phase] = self.rise.get(phase, 0) + peak - self.last
            self.last = peak

    def metrics(self) -> dict[str, float]:
        return {f"memory_peak_rise_mib_{phase}": rise / 2**20 for phase, rise in self.rise.items()}


class MemoryWatch:
    """Warns once, in one line, when the resident memory passes ``factor`` x its size at the first
    reading after prefill (``factor`` <= 0: never). The replay grows by design, so its bytes are
    added to the baseline: the warning is about memory the replay does not explain."""

    def __init__(self, factor: float):
        self.factor = float(factor)
        self.baseline: tuple[int, int] | None = None  # (rss, replay bytes) at the first reading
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
            return (
                f"warning: resident memory {rss / 2**30:.2f} GiB at step {step} is over {self.factor:g}x its "
                f"{self.baseline[0] / 2**30:.2f} GiB after prefill (plus the replay's growth, "
                f"{(replay_bytes - self.baseline[1]) / 2**30:.2f} GiB): a leak? memory_rss_gib in metrics.jsonl "
                f"has the curve (memory_warn_factor sets the bar)"
            )
        return None
