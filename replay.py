"""Replay: an in-memory FIFO ring of steps, plus every finished episode as a compressed npz.

A step is a dict of arrays: the observation keys, ``action`` (the action that led to this step;
zeros on the first step), ``reward`` (received on arriving here), ``is_first``, ``is_last``,
``is_terminal``. Images stay uint8. Sequences of ``length`` consecutive steps are sampled with a
uniformly random start; they may cross episode boundaries, which ``is_first`` marks for the RSSM.
"""

from __future__ import annotations

import datetime
import io
import mmap
import pathlib
import sys
import uuid
from typing import Mapping

import numpy as np

import storage


# Per-step bookkeeping an episode file may hold that is not an observation and is never replayed:
# ``plan_replan`` (1 where the planner made a new plan at that observation; planning runs only,
# for visualize.py's episode video).
EPISODE_ONLY_KEYS = ("plan_replan",)


def lazy_zeros(shape: tuple, dtype) -> np.ndarray:
    """A zero array on an anonymous memory map: the kernel hands out zero pages as they are first
    written, so a 1M-step image ring costs memory only as steps arrive. (``np.zeros`` is lazy only
    while malloc maps large blocks itself, which :func:`machine.keep_freed_memory` turns off.)"""
    dtype = np.dtype(dtype)
    size = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if size == 0:
        return np.zeros(shape, dtype)
    return np.frombuffer(mmap.mmap(-1, size), dtype=dtype).reshape(shape)


class Replay:
    """FIFO ring of the most recent ``capacity`` steps. Arrays are allocated on the first add, as
    :func:`lazy_zeros`: memory grows only as steps arrive."""

    def __init__(self, capacity: int):
        if capacity <= 0:
            raise ValueError(f"dataset_size must be positive, got {capacity}")
        self.capacity = int(capacity)
        self._arrays: dict[str, np.ndarray] = {}
        self._next = 0  # physical index of the next write
        self._size = 0  # number of valid steps
        self.total_added = 0

    def __len__(self) -> int:
        return self._size

    @property
    def nbytes(self) -> int:
        """Bytes the stored steps occupy (``len(self)`` rows of every array; the ring's untouched
        rows cost no memory, see :func:`lazy_zeros`)."""
        return sum(self._size * a[0].nbytes for a in self._arrays.values()) if self._size else 0

    def add(self, step: Mapping[str, np.ndarray]) -> None:
        """One step; its :data:`EPISODE_ONLY_KEYS` stay out of the replay."""
        if any(k in step for k in EPISODE_ONLY_KEYS):
            step = {k: v for k, v in step.items() if k not in EPISODE_ONLY_KEYS}
        if not self._arrays:
            for key, value in step.items():
                value = np.asarray(value)
                self._arrays[key] = lazy_zeros((self.capacity, *value.shape), value.dtype)
        elif step.keys() != self._arrays.keys():
            raise ValueError(f"step keys {sorted(step)} differ from replay keys {sorted(self._arrays)}")
        for key, value in step.items():
            self._arrays[key][self._next] = value
        self._next = (self._next + 1) % self.capacity
        self._size = min(self._size + 1, self.capacity)
        self.total_added += 1

    def add_episode(self, episode: Mapping[str, np.ndarray]) -> None:
        length = len(episode["reward"])
        for t in range(length):
            self.add({k: v[t] for k, v in episode.items()})

    def sample(self, batch_size: int, length: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """``batch_size`` sequences of ``length`` steps -> ``{key: [B, T, ...]}``."""
        if self._size < length:
            raise ValueError(f"replay holds {self._size} steps, fewer than batch_length {length}")
        oldest = (self._next - self._size) % self.capacity
        starts = rng.integers(0, self._size - length + 1, size=batch_size)
        index = (oldest + starts[:, None] + np.arange(length)[None]) % self.capacity
        return {key: array[index] for key, array in self._arrays.items()}


# --------------------------------------------------------------------------- episodes on disk


def save_episode(directory: pathlib.Path, episode: Mapping[str, np.ndarray]) -> pathlib.Path:
    """Write ``episode`` atomically as ``<time>-<id>-<length>.npz``; names sort chronologically."""
    directory = pathlib.Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    stamp = datetime.datetime.now().strftime("%Y%m%dT%H%M%S%f")
    length = len(episode["reward"])
    path = directory / f"{stamp}-{uuid.uuid4().hex[:8]}-{length}.npz"
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **episode)
    storage.atomic_write_bytes(path, buffer.getvalue())
    return path


DAMAGED = "damaged"


def load_episodes(directory: pathlib.Path, max_steps: int | None = None) -> list[dict[str, np.ndarray]]:
    """The newest episodes in ``directory`` holding at most ``max_steps`` steps, oldest first.

    A file that cannot be read (writes are atomic, so it was damaged afterwards: a disk error, a
    bad copy) is moved to ``directory/damaged/`` with a one-line warning; nothing is deleted.
    """
    directory = pathlib.Path(directory)
    if not directory.exists():
        return []
    episodes, total = [], 0
    for path in sorted(directory.glob("*.npz"), reverse=True):
        try:
            with np.load(path) as data:
                episode = {k: data[k] for k in data.files}
            if "reward" not in episode:
                raise ValueError("no 'reward' array")
        except Exception as error:
            quarantine = directory / DAMAGED
            quarantine.mkdir(exist_ok=True)
            path.rename(quarantine / path.name)
            print(
                f"warning: cannot read replay episode {path.name} ({type(error).__name__}: {error}); moved it to "
                f"{quarantine} and going on without it",
                file=sys.stderr,
            )
            continue
        total += len(episode["reward"])
        if max_steps is not None and total > max_steps and episodes:
            break
        episodes.append(episode)
    return episodes[::-1]


def episode_batch(episode: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A whole episode as one sequence, ``{key: [1, T, ...]}`` (episode-only keys left out): to
    filter it through the world model in analysis scripts."""
    return {k: v[None] for k, v in episode.items() if k not in EPISODE_ONLY_KEYS}


def sample_windows(
    episodes: list[Mapping[str, np.ndarray]], count: int, length: int, rng: np.random.Generator
) -> dict[str, np.ndarray] | None:
    """``count`` windows of ``length`` steps, each from a random episode long enough and a random
    start -> ``{key: [count, length, ...]}`` (episode-only keys left out), or None when no episode
    is that long. For analysis and videos; training samples from :class:`Replay`."""
    long_enough = [e for e in episodes if len(e["reward"]) >= length]
    if not long_enough:
        return None
    picks = []
    for _ in range(count):
        episode = long_enough[rng.integers(len(long_enough))]
        start = rng.integers(0, len(episode["reward"]) - length + 1)
        picks.append({k: v[start : start + length] for k, v in episode.items() if k not in EPISODE_ONLY_KEYS})
    return {k: np.stack([p[k] for p in picks]) for k in picks[0]}
