"""Where a running process's resident memory lives, sampled by kind of mapping: the one for a long run's growth.

    python scripts/studies/memory_by_mapping.py PID [--every 300] [--out samples.jsonl]
    python scripts/studies/memory_by_mapping.py PID --once          # one sample, every mapping by name

Every ``--every`` seconds, until the process ends, appends one JSON line to ``--out`` (or prints it):
``t`` (seconds since the epoch) and the resident MiB (``Rss`` of ``/proc/PID/smaps``) in

* ``heap``: glibc's main arena (``[heap]``); with ``machine.keep_freed_memory`` (the training loop's
  default on CPU) nothing is returned to the kernel, so it holds the allocator's high-water mark;
* ``replay``: shared anonymous maps (``/dev/zero (deleted)``), which is what ``replay.lazy_zeros``
  makes: the replay ring, resident page by page as steps arrive (the loop's ``replay_gib`` counts it);
* ``anon``: other anonymous maps (thread arenas, stacks of threads, torch's own);
* ``files``: mapped files (the libraries' pages as they are first touched).

The training loop logs only the total (``memory_rss_gib``); this tells which of the four grows.
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import sys
import time

MAPPING = re.compile(r"^[0-9a-f]+-[0-9a-f]+ ")


def by_name(pid: int) -> collections.Counter:
    """Resident KiB per mapping name (anonymous maps as ``[anon]``)."""
    resident: collections.Counter = collections.Counter()
    name = "[anon]"
    with open(f"/proc/{pid}/smaps") as smaps:
        for line in smaps:
            if MAPPING.match(line):
                fields = line.split()
                name = " ".join(fields[5:]) if len(fields) > 5 else "[anon]"
            elif line.startswith("Rss:"):
                resident[name] += int(line.split()[1])
    return resident


def kind(name: str) -> str:
    if name == "[heap]":
        return "heap"
    if name.startswith("/dev/zero"):
        return "replay"
    if name.startswith("/"):
        return "files"
    return "anon"  # [anon], [stack], [anon:...], [vdso] and the like


def sample(pid: int) -> dict:
    kinds = collections.Counter()
    for name, kib in by_name(pid).items():
        kinds[kind(name)] += kib
    return {"t": time.time(), **{f"{k}_mib": kinds[k] / 1024 for k in ("heap", "replay", "anon", "files")}}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("pid", type=int)
    parser.add_argument("--every", type=float, default=300.0, help="seconds between samples")
    parser.add_argument("--out", help="append the samples here (default: print them)")
    parser.add_argument("--once", action="store_true", help="print every mapping's resident MiB once, then stop")
    args = parser.parse_args(argv)
    try:
        if args.once:
            for name, kib in by_name(args.pid).most_common():
                print(f"{kib / 1024:9.1f} MiB  {kind(name):6}  {name}")
            return
        while True:
            line = json.dumps(sample(args.pid))
            if args.out:
                with open(args.out, "a") as out:
                    out.write(line + "\n")
            else:
                print(line, flush=True)
            time.sleep(args.every)
    except FileNotFoundError:  # the process ended
        if args.once:
            sys.exit(f"no process {args.pid}")


if __name__ == "__main__":
    main()
