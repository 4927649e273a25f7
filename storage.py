"""Files a run writes and the bookkeeping of its run directory: atomic writes (temp file, fsync,
rename: :func:`atomic_write_bytes`, :func:`atomic_torch_save`), the temp files a killed writer
leaves (:func:`remove_stale_temp_files`), a full disk (:func:`is_disk_full`), the one-run-per-logdir
lock (:class:`LogdirLock`) and the done marker of a finished run (:data:`DONE_MARKER`).
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import pathlib
import shutil
import sys
import time
from typing import Any

import torch

import configuration


# --------------------------------------------------------------------------- atomic writes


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
        except OSError:  # a filesystem without hard links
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


# --------------------------------------------------------------------------- the logdir's lock and done marker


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
                            print(
                                f"waiting up to {wait:.0f} s for process {pid} to leave {self.path.parent}",
                                file=sys.stderr,
                                flush=True,
                            )
                            told = True
                        time.sleep(0.5)
                        attempts = 0
                        continue
                    raise configuration.ConfigError(
                        f"{self.path.parent} is in use by process {pid} (its lock file {self.path}); "
                        f"stop it first, or use another --logdir"
                    ) from None
                with contextlib.suppress(FileNotFoundError):
                    self.path.unlink()  # left by a process that is gone: take it over
                continue
            with os.fdopen(fd, "w") as f:
                f.write(f"{os.getpid()}\n")
            self._held = True
            return
        raise configuration.ConfigError(f"cannot take the lock {self.path}; another process keeps creating it")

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
