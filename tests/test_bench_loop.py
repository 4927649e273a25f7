"""scripts/bench_loop.py: exclusive section timing, and a breakdown of a tiny maze run."""

import json
import sys
import time

import pytest

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1] / "scripts"))
import bench_loop  # noqa: E402


def test_a_nested_section_counts_only_for_itself():
    clock = bench_loop.SectionClock()
    clock.enabled = True
    with clock.section("outer"):
        time.sleep(0.05)
        with clock.section("inner"):
            time.sleep(0.1)
        time.sleep(0.05)
    assert clock.seconds["inner"] == pytest.approx(0.1, abs=0.03)
    assert clock.seconds["outer"] == pytest.approx(0.1, abs=0.03)  # its own 2 x 0.05 s, not 0.2 s
    assert clock.calls == {"outer": 1, "inner": 1}


def test_wrapping_is_undone_after_the_measurement():
    import dreamer

    original = dreamer.Dreamer.update
    with bench_loop.instrumented(bench_loop.SectionClock()):
        assert dreamer.Dreamer.update is not original
    assert dreamer.Dreamer.update is original


@pytest.mark.slow
def test_breakdown_of_a_tiny_maze_run(tmp_path, capsys):
    out = tmp_path / "loop.json"
    assert (
        bench_loop.main(
            ["--configs", "maze", "tiny", "--steps", "40", "--warmup", "5", "--modes", "plan", "--out", str(out)]
        )
        == 0
    )
    result = json.loads(out.read_text())["results"]["plan"]
    assert result["steps"] == 40 and result["planning_calls"] > 0 and result["calls"]["env"] >= 40
    sections = result["sections_s"]
    assert all(v >= 0 for v in sections.values()) and sections["update"] > 0 and sections["planning_call"] > 0
    assert sum(sections.values()) == pytest.approx(result["seconds"], rel=0.02)  # the sections tile the run
    assert "| planning_call |" in capsys.readouterr().out
