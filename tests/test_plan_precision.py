"""plan_precision auto: the CPU-flag reading, the choice by timing, and the run printing and logging it."""

import json

import pytest
import torch

import dreamer
import tools
from planner import precision

# Excerpts of /proc/cpuinfo of the two kinds of machine this project runs on.
XEON_AMX = """processor\t: 0
vendor_id\t: GenuineIntel
model name\t: Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz
flags\t\t: fpu vme sse sse2 avx avx2 avx512f avx512bw avx512_bf16 amx_bf16 amx_tile amx_int8
bugs\t\t: spectre_v1

processor\t: 1
flags\t\t: fpu
"""
EPYC_AVX2 = """processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 7B12
flags\t\t: fpu vme sse sse2 avx avx2 fma bmi2 sha_ni
"""
AVX512_BF16_ONLY = "flags\t\t: avx2 avx512f avx512_bf16\n"


def test_cpu_flags_read_the_first_processor():
    assert "amx_bf16" in precision.cpu_flags(XEON_AMX) and "fpu" in precision.cpu_flags(XEON_AMX)
    assert precision.cpu_flags("") == set() and precision.cpu_flags("model name: x\n") == set()


@pytest.mark.parametrize(
    "cpuinfo, native, words",
    [
        (XEON_AMX, True, "the CPU has amx_bf16 and avx512_bf16"),
        (AVX512_BF16_ONLY, True, "the CPU has avx512_bf16"),
        (EPYC_AVX2, False, "the CPU has no native bf16"),
        ("", False, "the CPU has no native bf16"),
    ],
)
def test_native_bf16_from_the_flags(cpuinfo, native, words):
    answer, reason = precision.native_bf16(torch.device("cpu"), cpuinfo)
    assert answer is native and reason.startswith(words)


class FakeClock:
    now = 0.0

    def perf_counter(self):
        return self.now


class FakeRollout:
    """A rollout whose call takes a set time per precision on a fake clock, to test the choice alone
    (real sleeps are too noisy on a loaded machine for a 5% margin)."""

    def __init__(self, seconds, clock=None):
        self.precision, self.seconds, self.calls, self.clock = 32, seconds, [], clock or FakeClock()

    def __call__(self):
        self.calls.append(self.precision)
        self.clock.now += self.seconds[self.precision]


def test_without_native_bf16_fp32_is_chosen_without_timing():
    rollout = FakeRollout({16: 0.0, 32: 0.0})
    rollout.precision = 16
    choice, reason = precision.choose(rollout, rollout, torch.device("cpu"), cpuinfo=EPYC_AVX2)
    assert (choice, rollout.precision, rollout.calls) == (32, 32, [])
    assert reason.startswith("fp32: the CPU has no native bf16")


@pytest.mark.parametrize(
    "seconds, expected",
    [
        ({16: 0.002, 32: 0.02}, 16),  # bf16 10x faster
        ({16: 0.02, 32: 0.002}, 32),  # bf16 10x slower (emulated)
        ({16: 0.019, 32: 0.02}, 32),
    ],
)  # 5% faster: under the margin
def test_with_native_bf16_the_faster_precision_is_chosen(seconds, expected, monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(precision, "time", clock)
    rollout = FakeRollout(seconds, clock)
    choice, reason = precision.choose(rollout, rollout, torch.device("cpu"), cpuinfo=XEON_AMX, repeats=3)
    assert choice == expected and rollout.precision == expected
    assert rollout.calls == [32] * 4 + [16] * 4  # a warm-up and 3 timed calls each
    assert ("bf16: the CPU has amx_bf16" if expected == 16 else "fp32: the CPU has amx_bf16") in reason
    assert f"{1000 * seconds[16]:.1f} ms in bf16, {1000 * seconds[32]:.1f} ms in fp32" in reason


def test_config_takes_auto_16_and_32_and_names_them_on_a_bad_value():
    assert tools.load_config([], []).plan_precision == "auto"
    assert tools.load_config([], ["--plan_precision", "16"]).plan_precision == 16
    with pytest.raises(tools.ConfigError, match="plan_precision' got 'fast'; allowed: auto"):
        tools.load_config([], ["--plan_precision", "fast"])


def push_right(logdir, *extra):
    from tests import synthetic  # noqa: F401  (registers PushRight-v0)

    return tools.load_config(
        ["tiny"],
        [
            "--task",
            "gym_tests.synthetic:PushRight-v0",
            "--action_repeat",
            "1",
            "--encoder.mlp_keys",
            ".*",
            "--encoder.cnn_keys",
            "$^",
            "--decoder.mlp_keys",
            ".*",
            "--decoder.cnn_keys",
            "$^",
            "--prefill",
            "20",
            "--logdir",
            str(logdir),
            *extra,
        ],
    )


def test_a_run_with_auto_prints_and_logs_its_choice(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(precision, "read_cpuinfo", lambda: EPYC_AVX2)
    dreamer.train(push_right(tmp_path, "--plan_precision", "auto", "--steps", "40"))
    err = capsys.readouterr().err
    assert err.count("plan_precision auto -> fp32: the CPU has no native bf16") == 1
    logged = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert {"step": 0, "plan_precision": 32.0} in logged


def test_a_run_with_auto_on_a_bf16_cpu_times_both_precisions_on_the_real_rollout(tmp_path, capsys, monkeypatch):
    """With native bf16 the choice runs the agent's own planning call at fp32 and then bf16 on
    one rollout (a stand-in rollout in the tests above cannot show that the switch works)."""
    monkeypatch.setattr(precision, "read_cpuinfo", lambda: XEON_AMX)
    dreamer.train(push_right(tmp_path, "--plan_precision", "auto", "--steps", "40"))
    err = capsys.readouterr().err
    assert err.count("plan_precision auto -> ") == 1 and "a planning call took" in err
    logged = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    chosen = [row["plan_precision"] for row in logged if "plan_precision" in row]
    assert chosen and chosen[0] in (16.0, 32.0)


def test_cpu_precision_16_warns_without_native_bf16(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(precision, "read_cpuinfo", lambda: EPYC_AVX2)
    dreamer.train(push_right(tmp_path, "--use_plan", "False", "--cpu_precision", "16", "--steps", "30"))
    assert "warning: cpu_precision 16 on a CPU without native bf16" in capsys.readouterr().err


def test_update_precision_auto_is_fp32_on_avx2_without_timing_and_bf16_only_when_faster():
    cpu = torch.device("cpu")
    calls = []

    def timer(seconds):
        def time_update(p):
            calls.append(p)
            return seconds[p]

        return time_update

    assert (
        precision.choose_update(timer({32: 1.0, 16: 0.1}), cpu, EPYC_AVX2)[0] == 32 and calls == []
    )  # emulated: never timed
    assert precision.choose_update(timer({32: 1.0, 16: 0.5}), cpu, XEON_AMX)[0] == 16
    choice, reason = precision.choose_update(timer({32: 1.0, 16: 0.95}), cpu, XEON_AMX)
    assert choice == 32 and "10% faster" in reason  # within the margin: fp32
    assert sorted(calls) == [16, 16, 32, 32]


def test_cpu_precision_auto_on_an_avx2_cpu_trains_in_fp32_and_logs_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(precision, "read_cpuinfo", lambda: EPYC_AVX2)
    dreamer.train(push_right(tmp_path, "--use_plan", "False", "--cpu_precision", "auto", "--steps", "30"))
    err = capsys.readouterr().err
    assert err.count("cpu_precision auto -> fp32: the CPU has no native bf16") == 1
    logged = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert {"step": 0, "cpu_precision": 32.0} in logged


def test_cpu_precision_auto_on_a_bf16_cpu_times_the_real_update_and_leaves_the_run_as_it_was(
    tmp_path, capsys, monkeypatch
):
    """The timing runs the agent's own losses in both precisions; the same seed then logs the same
    losses as a run whose precision was forced to the same choice (the timing touched no weights,
    gradients or RNG state)."""
    monkeypatch.setattr(precision, "read_cpuinfo", lambda: XEON_AMX)
    dreamer.train(
        push_right(
            tmp_path / "auto", "--use_plan", "False", "--cpu_precision", "auto", "--steps", "60", "--log_every", "20"
        )
    )
    err = capsys.readouterr().err
    assert err.count("cpu_precision auto -> ") == 1 and "an update's forward and backward took" in err
    logged = [json.loads(line) for line in (tmp_path / "auto" / "metrics.jsonl").read_text().splitlines()]
    chosen = int(next(row["cpu_precision"] for row in logged if "cpu_precision" in row))
    dreamer.train(
        push_right(
            tmp_path / "forced",
            "--use_plan",
            "False",
            "--cpu_precision",
            str(chosen),
            "--steps",
            "60",
            "--log_every",
            "20",
        )
    )
    forced = [json.loads(line) for line in (tmp_path / "forced" / "metrics.jsonl").read_text().splitlines()]
    losses = lambda rows: [row["model_loss"] for row in rows if "model_loss" in row]
    assert losses(logged) and losses(logged) == losses(forced)
