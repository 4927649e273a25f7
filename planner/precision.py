"""``plan_precision: auto``: bfloat16 planning where the hardware runs it natively and it is faster.

bf16 autocast halves the planning call at DMC sizes on a CPU with AMX (results/bench/performance.md),
gains nothing at maze_small sizes, and on a CPU without native bf16 (AVX2 only) it is emulated and
was measured 5.7x slower. So ``auto`` decides per machine and per model:

* CUDA: bf16 where the GPU supports it (``torch.cuda.is_bf16_supported()``), else fp32;
* CPU: fp32 unless ``/proc/cpuinfo`` lists a native bf16 instruction set (``amx_bf16`` or
  ``avx512_bf16``); where it does, one warm-up and ``repeats`` timed planning calls in each precision
  on the model at hand, and bf16 only when its median is below ``margin`` x fp32's.
"""

from __future__ import annotations

import pathlib
import statistics
import time
from typing import Callable

import torch

NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_flags(cpuinfo: str) -> set[str]:
    """The ``flags`` of the first processor in a ``/proc/cpuinfo`` text (empty when none is listed)."""
    for line in cpuinfo.splitlines():
        name, _, value = line.partition(":")
        if name.strip() == "flags":
            return set(value.split())
    return set()


def read_cpuinfo() -> str:
    try:
        return pathlib.Path("/proc/cpuinfo").read_text()
    except OSError:  # not Linux: no flags, so fp32
        return ""


def native_bf16(device: torch.device, cpuinfo: str | None = None) -> tuple[bool, str]:
    """Whether ``device`` runs bf16 natively -> ``(answer, the reason in words)``."""
    if device.type == "cuda":
        if torch.cuda.is_bf16_supported():
            return True, f"{torch.cuda.get_device_name(device)} supports bf16"
        return False, f"{torch.cuda.get_device_name(device)} has no native bf16"
    flags = cpu_flags(read_cpuinfo() if cpuinfo is None else cpuinfo)
    found = [f for f in NATIVE_BF16_FLAGS if f in flags]
    if found:
        return True, f"the CPU has {' and '.join(found)}"
    return False, f"the CPU has no native bf16 ({' or '.join(NATIVE_BF16_FLAGS)} not in /proc/cpuinfo)"


def median_seconds(call: Callable[[], object], repeats: int) -> float:
    call()  # warm-up: buffers, weight casts
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        call()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def choose(
    rollout,
    plan_call: Callable[[], object],
    device: torch.device,
    cpuinfo: str | None = None,
    repeats: int = 3,
    margin: float = 0.9,
) -> tuple[int, str]:
    """The precision for ``rollout`` (a :class:`planner.candidates.CandidateRollout`) -> ``(16 or 32,
    the reason in words)``; ``plan_call()`` runs one planning call with ``rollout`` at its current
    precision. ``rollout.precision`` is left at the choice."""
    native, reason = native_bf16(device, cpuinfo)
    if not native:
        rollout.precision = 32
        return 32, f"fp32: {reason}"
    if device.type == "cuda":
        rollout.precision = 16
        return 16, f"bf16: {reason}"
    seconds = {}
    for precision in (32, 16):
        rollout.precision = precision
        seconds[precision] = median_seconds(plan_call, repeats)
    faster = seconds[16] < margin * seconds[32]
    rollout.precision = 16 if faster else 32
    timing = f"a planning call took {1000 * seconds[16]:.1f} ms in bf16, {1000 * seconds[32]:.1f} ms in fp32"
    if faster:
        return 16, f"bf16: {reason} and {timing}"
    return 32, f"fp32: {reason}, but {timing} (bf16 must be {1 - margin:.0%} faster)"


def choose_update(
    time_update: Callable[[int], float], device: torch.device, cpuinfo: str | None = None, margin: float = 0.9
) -> tuple[int, str]:
    """``cpu_precision: auto`` for the update on a CPU -> ``(16 or 32, the reason in words)``.

    ``time_update(precision)`` returns the seconds of one update-like call (forward and backward)
    in that precision; it is called only where the CPU has native bf16 (an AVX2-only CPU is fp32
    without a measurement: it emulates bf16). bf16 when its time is below ``margin`` x fp32's."""
    if device.type != "cpu":
        raise ValueError("choose_update is for the CPU; on CUDA the config's precision applies")
    native, reason = native_bf16(device, cpuinfo)
    if not native:
        return 32, f"fp32: {reason}"
    seconds = {precision: time_update(precision) for precision in (32, 16)}
    timing = f"an update's forward and backward took {seconds[16]:.2f} s in bf16, {seconds[32]:.2f} s in fp32"
    if seconds[16] < margin * seconds[32]:
        return 16, f"bf16: {reason} and {timing}"
    return 32, f"fp32: {reason}, but {timing} (bf16 must be {1 - margin:.0%} faster)"
