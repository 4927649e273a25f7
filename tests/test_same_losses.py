"""The loop's behaviour pinned: seeded tiny runs (the maze, DMC, a gym env; planner on and off) must
log the losses recorded in ``tests/fixtures/tiny_losses.json``. A restructuring of the training loop,
the agent or the tools must leave them where they were; a deliberate change of behaviour re-records
them (and says so in its commit):

    OMP_NUM_THREADS=1 python -m tests.test_same_losses --record

Each run is its own process (``dreamer.py``, as a user runs it): DMC and MiniWorld must not share one.
Runs are short (50 policy steps after a 100-step random prefill, ~20 updates) so that the float
differences between CPU kinds (AVX2 against AVX-512 reductions) stay far below the tolerance, while
any change to what the loop computes moves the losses by much more.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import subprocess
import sys
import tempfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "tiny_losses.json"
VECTOR = [
    "--encoder.mlp_keys",
    ".*",
    "--encoder.cnn_keys",
    "$^",
    "--decoder.mlp_keys",
    ".*",
    "--decoder.cnn_keys",
    "$^",
]
SUITES = {
    "maze": ["--configs", "maze", "tiny"],
    "dmc": ["--configs", "dmc_proprio", "tiny", "--task", "dmc_walker_stand"],
    "gym": ["--configs", "tiny", "--task", "gym_Pendulum-v1", *VECTOR],
}
COMMON = [
    "--seed",
    "3",
    "--steps",
    "150",
    "--prefill",
    "100",
    "--log_every",
    "70",
    "--eval_every",
    "1e9",
    "--checkpoint_every",
    "1e9",
    "--action_repeat",
    "1",
    "--device",
    "cpu",
]
RUNS = {
    f"{suite}_{'plan' if plan else 'no_plan'}": [*args, *COMMON, "--use_plan", str(plan)]
    for suite, args in SUITES.items()
    for plan in (True, False)
}
# The metrics compared: the world model's, the actor-critic's and (planner on) the planner's and meta-head's.
KEYS = (
    "model_loss",
    "kl",
    "reward_loss",
    "cont_loss",
    "prior_entropy",
    "actor_loss",
    "critic_loss",
    "actor_entropy",
    "imag_return",
    "plan_chosen_score",
    "plan_candidate_entropy",
    "meta_value_loss",
    "meta_entropy",
)
RTOL = 2e-3


def run(name: str, logdir: pathlib.Path) -> dict[str, float]:
    """One fixture run -> the compared metrics of its last log line that has losses."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
    cmd = [sys.executable, str(ROOT / "dreamer.py"), *RUNS[name], "--logdir", str(logdir)]
    result = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    lines = [json.loads(line) for line in (logdir / "metrics.jsonl").read_text().splitlines()]
    last = [line for line in lines if "model_loss" in line][-1]
    return {"step": last["step"], **{k: last[k] for k in KEYS if k in last}}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(RUNS))
def test_a_seeded_tiny_run_logs_the_recorded_losses(name, tmp_path):
    recorded = json.loads(FIXTURE.read_text())["runs"][name]
    measured = run(name, tmp_path / name)
    assert measured["step"] == recorded["step"]
    assert set(measured) == set(recorded), f"metrics logged changed: {sorted(set(measured) ^ set(recorded))}"
    off = {
        k: (recorded[k], measured[k])
        for k in recorded
        if not math.isclose(measured[k], recorded[k], rel_tol=RTOL, abs_tol=1e-6)
    }
    assert not off, f"{name}: recorded vs measured {off}"


def record() -> None:
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in RUNS:
            runs[name] = run(name, pathlib.Path(tmp) / name)
            print(name, runs[name], flush=True)
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")), "?")
    FIXTURE.parent.mkdir(exist_ok=True)
    FIXTURE.write_text(
        json.dumps({"recorded_on": cpu, "commands": {k: " ".join(v) for k, v in RUNS.items()}, "runs": runs}, indent=1)
        + "\n"
    )


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python -m tests.test_same_losses --record")
    record()
