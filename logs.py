"""What a run reports while it trains: scalars to TensorBoard and ``metrics.jsonl``
(:class:`Logger`, with videos as animated GIFs: :func:`encode_gif`), metric means over a log
interval (:class:`MetricAccumulator`), rates (:class:`Timer`), the progress bar
(:func:`progress_bar`) and its ETA (:class:`RunEta`, :func:`format_duration`).
"""

from __future__ import annotations

import io
import json
import math
import pathlib
import time
from typing import Mapping

import numpy as np
import torch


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
    images = [
        Image.fromarray(frame).quantize(256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
        for frame in frames
    ]
    buffer = io.BytesIO()
    images[0].save(
        buffer,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        loop=0,
        duration=max(20, int(round(1000.0 / fps))),
        optimize=False,
    )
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
        image = Summary.Image(
            height=frames.shape[1],
            width=frames.shape[2],
            colorspace=frames.shape[3],
            encoded_image_string=encode_gif(frames, fps),
        )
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

    def __init__(
        self,
        total_steps: int,
        prefill: int,
        updates_per_step: float,
        pretrain: int,
        warmup: int = 1,
        budget: float = math.inf,
    ):
        self.budget = float(budget)  # training seconds the run may spend in all (time_budget; inf: none)
        self.total_steps, self.prefill = int(total_steps), int(prefill)
        self.updates_per_step, self.pretrain = float(updates_per_step), int(pretrain)
        self.warmup = int(warmup)
        self.step_seconds = self.update_seconds = 0.0  # summed measured costs, after the warm-up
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
        return max(self.total_steps - max(step, self.prefill), 0) * self.updates_per_step + max(
            self.pretrain - pretrain_done, 0
        )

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
        line = (
            f"estimated wall time of the whole run on this machine: {format_duration(total)} "
            f"({self.updates_left(0, 0):,.0f} updates at {self.per_update():.2f} s, {self.total_steps:,} env "
            f"steps at {1000 * self.per_step():.0f} ms; measured over {self.updates_measured} updates and "
            f"{self.steps_measured} steps)"
        )
        if self.budget < total:
            reach = self.steps_in(self.budget - elapsed, step, pretrain_done)
            line += (
                f"; the time budget ({format_duration(self.budget)}) ends it first, at about step "
                f"{reach:,} of {self.total_steps:,}"
            )
        elif device_type == "cpu" and total > 6 * 3600:
            line += (
                "; on a CPU, a GPU (device auto) or a CPU-sized block (maze_small, cpu_bench) is the way to a "
                "shorter run, or set time_budget"
            )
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

    return tqdm(
        total=total,
        initial=initial,
        unit="step",
        dynamic_ncols=True,
        mininterval=1.0,
        smoothing=0.05,
        bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}, {rate_fmt}{postfix}]",
    )
