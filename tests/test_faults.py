"""Fault injection: a tiny real training run is SIGKILLed at 20 random moments and rerun on the
same logdir each time (after one targeted kill of the first start between its first episode and
its first checkpoint); a final rerun completes. Planner off and on.

Invariants checked (see ``dreamer.train``: episodes are reloaded from ``train_eps``, the checkpoint
restores the counters, ``trim_metrics`` drops metric lines logged past the checkpoint):

1. no finished episode is ever lost, and every episode file on disk is complete;
2. the step counter never goes back past the last checkpoint;
3. the run completes: exit 0, ``done.json``, the checkpoint at exactly the requested steps.

A run killed before its first checkpoint restarts from scratch with the episodes on disk (its step
counter is the steps of the loaded episodes); that is expected, the invariant is the checkpoint's.
"""

import json
import os
import pathlib
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

import tools

ROOT = pathlib.Path(__file__).resolve().parents[1]
# tests/test_training.py's PUSH_RIGHT, with --use_plan left to the parameter.
PUSH_RIGHT = [
    "--task",
    "gym_tests.synthetic:PushRight-v0",
    "--action_repeat",
    "1",
    "--time_limit",
    "50",
    "--encoder.mlp_keys",
    ".*",
    "--encoder.cnn_keys",
    "$^",
    "--decoder.mlp_keys",
    ".*",
    "--decoder.cnn_keys",
    "$^",
    "--device",
    "cpu",
]
# 20 kills at 2-6 s get ~900-2300 steps done (planner off) and ~400-2000 (planner on: slower
# start-up and steps, so under load most kills land before the next checkpoint), depending on how
# busy the 2 cores are; the final rerun does the rest (10-65 s). On a faster machine 20 delays of
# 2-6 s can finish the run, so each attempt is also killed as soon as it writes a checkpoint past
# its share of the steps (attempt k of 20: k+1 / 21 of STEPS, 143 steps apart, more than the
# 100 between checkpoints): the kills always land before the end, at any machine speed.
STEPS = 3000
KILLS = 20
# Imports take ~2.2 s and the 100 prefill steps ~1.2 s more on one core (first checkpoint at ~3.5 s,
# an episode a second after it): kills at 2-6 s land in start-up, prefill, updates and checkpoints.
DELAY_S = (2.0, 6.0)


def episode_files(logdir: pathlib.Path) -> set[str]:
    directory = logdir / "train_eps"
    return {p.name for p in directory.glob("*.npz")} if directory.exists() else set()


def checkpoint_counters(logdir: pathlib.Path) -> dict | None:
    """The counters a rerun resumes from: ``checkpoint.pt``'s, or ``checkpoint.prev.pt``'s when a kill
    landed between the two renames of a checkpoint write (the old one moved aside, the new one not
    yet in place), as ``dreamer.read_checkpoint`` does."""
    for name in ("checkpoint.pt", "checkpoint.prev.pt"):
        try:
            return torch.load(logdir / name, map_location="cpu", weights_only=False)["counters"]
        except FileNotFoundError:
            continue
    return None


def file_version(path: pathlib.Path):
    try:
        stat = path.stat()
    except FileNotFoundError:
        return None
    return stat.st_ino, stat.st_mtime_ns


def check_episodes_load(logdir: pathlib.Path, names: set[str], context: str) -> None:
    for name in sorted(names):
        try:
            with np.load(logdir / "train_eps" / name) as data:
                arrays = {k: data[k] for k in data.files}
        except Exception as error:  # noqa: BLE001 - the message names the file and the error
            raise AssertionError(
                f"{context}: episode {name} exists but does not load ({type(error).__name__}: "
                f"{error}); episodes are written atomically, so a file that exists must be "
                f"complete"
            ) from error
        length = int(name.rsplit("-", 1)[1].removesuffix(".npz"))
        assert "reward" in arrays and len(arrays["reward"]) == length, (
            f"{context}: episode {name} loads but holds {len(arrays.get('reward', []))} steps, its name says "
            f"{length}: a truncated or mixed-up episode"
        )
        assert arrays["is_last"][-1] == 1.0, f"{context}: episode {name} does not end with is_last: not finished"


@pytest.mark.slow
@pytest.mark.parametrize("use_plan", ["False", "True"])
def test_twenty_sigkills_lose_no_episode_never_rewind_the_checkpoint_and_the_run_completes(tmp_path, use_plan):
    steps = STEPS
    logdir = tmp_path / "run"
    cmd = [
        sys.executable,
        "dreamer.py",
        "--configs",
        "tiny",
        "--use_plan",
        use_plan,
        *PUSH_RIGHT,
        "--steps",
        str(steps),
        "--prefill",
        "100",
        "--checkpoint_every",
        "100",
        "--log_every",
        "100",
        "--logdir",
        str(logdir),
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    rng = random.Random(0)
    checkpoint_path = logdir / "checkpoint.pt"

    known_episodes: set[str] = set()  # every episode file that existed at the last kill
    last_checkpoint_step = None  # counters["step"] of the checkpoint on disk at the last kill
    checkpoint_steps = []  # every checkpoint step seen, in order
    kills = before_first_checkpoint = between_renames = 0
    started_all = time.monotonic()

    # One targeted kill first: as soon as the first episode is on disk, before the first checkpoint
    # (a ~0.5 s window that random delays hit rarely), so the from-scratch restart path always runs.
    with open(tmp_path / "targeted.log", "w") as out:
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 120
    while not episode_files(logdir) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None and episode_files(logdir), (tmp_path / "targeted.log").read_text()[-3000:]
    proc.kill()
    proc.wait()
    known_episodes = episode_files(logdir)
    check_episodes_load(logdir, known_episodes, "after the targeted kill")
    targeted_before_checkpoint = not checkpoint_path.exists()
    if not targeted_before_checkpoint:
        last_checkpoint_step = checkpoint_counters(logdir)["step"]
    targeted_episodes = len(known_episodes)

    completed_early = None  # the attempt whose run finished before its kill moment, if any
    capped = 0  # kills at the progress cap rather than at the random delay
    for attempt in range(KILLS):
        delay = rng.uniform(*DELAY_S)
        step_cap = steps * (attempt + 1) // (KILLS + 1)
        log = tmp_path / f"attempt{attempt:02d}.log"
        with open(log, "w") as out:
            proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)
        # The kill's delay counts from the run's first output (its imports are done): on a loaded
        # machine importing torch alone can outlast every delay, and a kill there tests nothing.
        waited = time.monotonic()
        while proc.poll() is None and not log.stat().st_size and time.monotonic() - waited < 120:
            time.sleep(0.02)
        started = time.monotonic()
        version = file_version(checkpoint_path)

        def poll_checkpoint() -> int | None:
            """Each checkpoint the run writes (atomically) is at or past the one it resumed from.
            Returns the step of a checkpoint written since the last call, else None."""
            nonlocal version
            if file_version(checkpoint_path) == version:
                return None
            version = file_version(checkpoint_path)
            if version is None:  # between the renames of a checkpoint write
                return None
            counters = checkpoint_counters(logdir)
            if counters is None:  # renamed away between the stat and the load
                return None
            step = counters["step"]
            assert last_checkpoint_step is None or step >= last_checkpoint_step, (
                f"attempt {attempt}: the resumed run wrote a checkpoint at step {step}, behind the checkpoint at "
                f"step {last_checkpoint_step} it should have resumed from: the step counter went back"
            )
            checkpoint_steps.append(step)
            return step

        at_cap = False
        while time.monotonic() - started < delay and proc.poll() is None:
            time.sleep(0.05)
            step = poll_checkpoint()
            if step is not None and step >= step_cap and step < steps:
                at_cap = True
                break
        if proc.poll() is None:
            proc.kill()
            kills += 1
            capped += at_cap
        proc.wait()
        output = log.read_text()
        assert proc.returncode in (0, -signal.SIGKILL), (
            f"attempt {attempt}: the run crashed with exit status {proc.returncode} before its kill at "
            f"{delay:.2f} s:\n{output[-3000:]}"
        )
        poll_checkpoint()

        # (1) no episode lost, every episode complete
        episodes = episode_files(logdir)
        lost = known_episodes - episodes
        assert not lost, (
            f"attempt {attempt}: {len(lost)} finished episode(s) present at the previous kill are gone "
            f"after this run: {sorted(lost)[:5]}; damaged/: "
            f"{sorted(p.name for p in (logdir / 'train_eps' / 'damaged').glob('*'))}"
        )
        check_episodes_load(logdir, episodes - known_episodes, f"after kill {attempt} at {delay:.2f} s")
        known_episodes = episodes

        # (2) a resumed run resumes at the checkpoint's step; the checkpoint never goes back
        if last_checkpoint_step is not None and "Resuming" in output:
            assert f"at step {last_checkpoint_step} " in output, (
                f"attempt {attempt}: the checkpoint on disk was at step {last_checkpoint_step} but the run said: "
                f"{[line for line in output.splitlines() if 'Resuming' in line]}"
            )
        counters = checkpoint_counters(logdir)
        between_renames += not checkpoint_path.exists() and counters is not None
        if counters is None:
            assert last_checkpoint_step is None, (
                f"attempt {attempt}: the checkpoint disappeared (neither checkpoint.pt nor checkpoint.prev.pt)"
            )
            before_first_checkpoint += 1
        else:
            assert last_checkpoint_step is None or counters["step"] >= last_checkpoint_step, (
                f"attempt {attempt}: checkpoint step {counters['step']} after this kill is behind step "
                f"{last_checkpoint_step} after the previous one: the step counter went back past a checkpoint"
            )
            last_checkpoint_step = counters["step"]
        if proc.returncode == 0:  # finished before its kill moment: a machine faster than this test is sized for
            completed_early = attempt
            break
        if (logdir / tools.DONE_MARKER).exists():
            # The kill landed after the run finished (final checkpoint, then done.json) and before the
            # process exited: right only if that checkpoint holds every step.
            assert counters is not None and counters["step"] >= steps, (
                f"attempt {attempt}: done.json written by a killed run at step "
                f"{None if counters is None else counters['step']} of {steps}"
            )
            completed_early = attempt
            break
    assert kills >= KILLS // 2, (
        f"only {kills} kills landed before the run finished {steps} steps by itself at "
        f"attempt {completed_early}: raise STEPS for this machine"
    )
    killed_s = time.monotonic() - started_all

    # (3) the final rerun completes
    final = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert final.returncode == 0, f"the final rerun after {kills} kills failed:\n{final.stderr[-3000:]}"
    assert "Resuming" in final.stderr and f"at step {last_checkpoint_step} " in final.stderr, (
        f"the final rerun did not resume from the checkpoint at step {last_checkpoint_step}: "
        f"{[line for line in final.stderr.splitlines() if 'Resuming' in line]}"
    )
    done = tools.read_done_marker(logdir)
    assert done is not None and done["frames"] >= steps, f"done.json missing or short of {steps} frames: {done}"
    counters = checkpoint_counters(logdir)
    assert counters["step"] == steps, f"final checkpoint at step {counters['step']}, not the requested {steps}"
    assert counters["step"] >= last_checkpoint_step

    episodes = episode_files(logdir)
    assert known_episodes <= episodes, f"the final rerun lost episodes: {sorted(known_episodes - episodes)[:5]}"
    check_episodes_load(logdir, episodes - known_episodes, "after the final rerun")
    damaged = list((logdir / "train_eps" / "damaged").glob("*"))
    assert not damaged, f"episodes were quarantined as unreadable: {[p.name for p in damaged]}"

    # (2) metrics: trim_metrics drops lines past the checkpoint on resume, so no key repeats a step
    lines = [json.loads(line) for line in (logdir / "metrics.jsonl").read_text().splitlines() if line]
    steps_by_key: dict[str, list[int]] = {}
    for line in lines:
        for key in line:
            if key != "step":
                steps_by_key.setdefault(key, []).append(line["step"])
    for key, logged in steps_by_key.items():
        bad = [(a, b) for a, b in zip(logged, logged[1:]) if b <= a]
        assert not bad, (
            f"metrics.jsonl: {key!r} steps are not strictly increasing, e.g. {bad[:3]}: lines a killed "
            f"run logged past its checkpoint were not trimmed on resume"
        )
    assert "model_loss" in steps_by_key, "no training metrics in metrics.jsonl"

    # (4) tally
    stale = list((logdir / "train_eps").glob(".*.tmp*")) + list(logdir.glob(".*.tmp*"))
    early = "" if completed_early is None else f" (attempt {completed_early} finished before its kill)"
    print(
        f"\n[faults use_plan={use_plan}] random kills {kills}{early} ({capped} at their progress cap, {before_first_checkpoint} before the first "
        f"checkpoint existed) after 1 targeted kill ({targeted_episodes} episode(s) on disk, checkpoint "
        f"{'absent' if targeted_before_checkpoint else 'present'}) in {killed_s:.0f} s; checkpoint steps seen "
        f"{checkpoint_steps}; resumed the final rerun at step {last_checkpoint_step}; "
        f"episodes on disk {len(episodes)}; final step {counters['step']}, "
        f"updates {counters['updates']}, episodes counter {counters['episodes']}; metric lines {len(lines)}; "
        f"stale temp files {len(stale)}; kills between checkpoint renames {between_renames}"
    )
