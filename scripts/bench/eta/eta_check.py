"""Is the ETA true? Run a training command, read its progress bar, stop after N updates.

  python scripts/bench/eta/eta_check.py --updates 320 --out eta.jsonl -- .venv/bin/python dreamer.py ...

Every progress-bar refresh (at most one a second) becomes a line of ``--out``: wall seconds since
start, env steps, updates and the ETA shown; the one-line whole-run estimate is kept too. The run is
stopped (SIGINT: a checkpoint, then exit) once ``--updates`` updates are shown. Compare the figure
shown after the first 20 updates with the time the next 200 took (``summary`` at the end).
"""

import argparse
import json
import re
import signal
import subprocess
import sys
import time

BAR = re.compile(r"(\d+)/(\d+) \[.*?updates (\d+), ep \d+, (ETA [^\]]*)\]")


def seconds(eta: str):
    if "unknown" in eta:
        return None
    total = 0
    for value, unit in re.findall(r"(\d+)([dhms])", eta):
        total += int(value) * {"d": 86400, "h": 3600, "m": 60, "s": 1}[unit]
    return total


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--updates", type=int, default=320)
    parser.add_argument("--out", required=True)
    parser.add_argument("command", nargs=argparse.REMAINDER)
    args = parser.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    started = time.monotonic()
    proc = subprocess.Popen(command, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    rows, buffer, stopping = [], b"", False
    with open(args.out, "w") as out:
        while True:
            chunk = proc.stderr.read1(4096)
            if not chunk:
                break
            buffer += chunk
            *pieces, buffer = re.split(rb"[\r\n]", buffer)
            for piece in pieces:
                text = piece.decode(errors="replace")
                now = time.monotonic() - started
                if text.startswith("estimated wall time"):
                    out.write(json.dumps({"t": now, "estimate": text}) + "\n")
                match = BAR.search(text)
                if match:
                    step, total, updates, eta = int(match[1]), int(match[2]), int(match[3]), match[4]
                    row = {
                        "t": now,
                        "step": step,
                        "total": total,
                        "updates": updates,
                        "eta": eta,
                        "eta_s": seconds(eta),
                    }
                    if not rows or rows[-1]["updates"] != updates or rows[-1]["eta"] != eta:
                        rows.append(row)
                        out.write(json.dumps(row) + "\n")
                        out.flush()
                    if updates >= args.updates and not stopping:
                        proc.send_signal(signal.SIGINT)
                        stopping = True
    proc.wait()
    print(json.dumps({"rows": len(rows), "last": rows[-1] if rows else None}))


if __name__ == "__main__":
    sys.exit(main())
