"""Study scripts under scripts/studies/ on hand-made inputs."""

import json
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "scripts" / "studies"))
import memory_curve  # noqa: E402


def test_memory_curve_reads_the_logs_and_measures_growth_past_the_first_update(tmp_path):
    rows = [
        {"step": 0, "memory_rss_gib": 1.0, "replay_gib": 0.0},
        {"step": 100, "episode_return": 3.0},  # no memory: skipped
        {"step": 200, "memory_rss_gib": 1.02, "replay_gib": 0.0},  # prefill plateau
        {"step": 300, "memory_rss_gib": 2.0, "replay_gib": 0.1},  # the first update's working set
        {"step": 400, "memory_rss_gib": 2.2, "replay_gib": 0.2},
    ]
    path = tmp_path / "metrics.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows) + '{"step": 5')  # a line cut by a kill
    read = memory_curve.read(path)
    assert read == [(0.0, 1.0, 0.0), (200.0, 1.02, 0.0), (300.0, 2.0, 0.1), (400.0, 2.2, 0.2)]
    s = memory_curve.summary(read, None)
    assert s["from_frames"] == 300 and s["logs"] == 2
    assert s["growth"] == pytest.approx(0.1) and s["growth_beyond_replay"] == pytest.approx(0.05)
    assert memory_curve.summary(read, 200)["from_frames"] == 200
