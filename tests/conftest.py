"""Shares the machine's cores between pytest-xdist's workers.

The suite runs in ``-n auto`` workers (pyproject.toml). Each worker's torch would otherwise take
every core for its own thread pool, and two pools on two cores oversubscribe them, which on
small matmuls costs more than the second worker saves. So each worker, and the subprocesses its
tests launch, gets ``cores // workers`` threads.
"""

import os

import torch

_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _workers > 1 and not os.environ.get("OMP_NUM_THREADS"):  # a thread count the user set stands
    _threads = max(1, (os.cpu_count() or 1) // _workers)
    os.environ["OMP_NUM_THREADS"] = str(_threads)
    torch.set_num_threads(_threads)
