"""Replay sampling, FIFO eviction and episodes on disk."""

import numpy as np
import pytest

import replay as replay_lib


def step(i):
    return {"image": np.full((2, 2, 3), i % 256, np.uint8), "reward": np.float32(i), "is_first": np.float32(i == 0)}


def test_fifo_keeps_the_newest_steps():
    buffer = replay_lib.Replay(capacity=5)
    for i in range(8):
        buffer.add(step(i))
    assert len(buffer) == 5 and buffer.total_added == 8
    batch = buffer.sample(200, 5, np.random.default_rng(0))
    # Only one window of 5 fits: the newest steps 3..7, in order.
    assert np.array_equal(batch["reward"], np.tile(np.arange(3, 8, dtype=np.float32), (200, 1)))
    assert batch["image"].dtype == np.uint8 and batch["image"].shape == (200, 5, 2, 2, 3)


def test_sampling_is_uniform_over_starts_and_consecutive():
    buffer = replay_lib.Replay(capacity=100)
    for i in range(30):
        buffer.add(step(i))
    batch = buffer.sample(5000, 4, np.random.default_rng(0))
    rewards = batch["reward"]
    assert np.all(np.diff(rewards, axis=1) == 1)  # consecutive steps
    counts = np.bincount(rewards[:, 0].astype(int), minlength=27)
    assert counts.min() > 100 and set(np.nonzero(counts)[0]) == set(range(27))  # every start 0..26


def test_sampling_too_early_is_an_error():
    buffer = replay_lib.Replay(capacity=10)
    buffer.add(step(0))
    with pytest.raises(ValueError, match="fewer than batch_length"):
        buffer.sample(1, 4, np.random.default_rng(0))


def test_episodes_round_trip_newest_first_capped(tmp_path):
    episodes = [{k: np.stack([step(i)[k] for i in range(n)]) for k in step(0)} for n in (3, 4, 5)]
    for episode in episodes:
        replay_lib.save_episode(tmp_path, episode)
    loaded = replay_lib.load_episodes(tmp_path)
    assert [len(e["reward"]) for e in loaded] == [3, 4, 5]
    assert np.array_equal(loaded[2]["image"], episodes[2]["image"])
    assert [len(e["reward"]) for e in replay_lib.load_episodes(tmp_path, max_steps=9)] == [4, 5]
    assert not list(tmp_path.glob(".*tmp*"))  # atomic writes leave no temp files


def test_a_damaged_episode_is_quarantined_and_loading_goes_on(tmp_path, capsys):
    episodes = [{k: np.stack([step(i)[k] for i in range(n)]) for k in step(0)} for n in (3, 4)]
    paths = [replay_lib.save_episode(tmp_path, episode) for episode in episodes]
    paths[0].write_bytes(paths[0].read_bytes()[:40])  # truncated on disk after it was written
    loaded = replay_lib.load_episodes(tmp_path)
    assert [len(e["reward"]) for e in loaded] == [4]
    assert not paths[0].exists() and (tmp_path / "damaged" / paths[0].name).exists()  # moved, not deleted
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and paths[0].name in err and "damaged" in err
    assert [len(e["reward"]) for e in replay_lib.load_episodes(tmp_path)] == [4]  # quiet the second time
    assert capsys.readouterr().err == ""


def test_a_large_ring_costs_memory_only_as_steps_arrive_even_with_freed_memory_kept():
    """200k steps of 64x64x3 images is a 2.4 GB ring: adding 100 steps after tools.keep_freed_memory
    must stay far below that, and the ring must live on its own anonymous map. The second check is
    the one that catches a return to np.zeros: in a fresh process calloc gets fresh, known-zero heap
    pages and stays lazy too; only in a long training process (a used heap) was it memset, 17.7 s
    for the 0.6 GB maze_small ring, which this test cannot stage reliably."""
    import pathlib
    import subprocess
    import sys

    script = (
        "import mmap, resource, numpy as np, tools, replay\n"
        "assert tools.keep_freed_memory()\n"
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "ring = replay.Replay(200_000)\n"
        "for t in range(100):\n"
        "    ring.add({'image': np.full((64, 64, 3), t % 256, np.uint8), 'reward': np.float32(t)})\n"
        "assert ring._arrays['image'][99, 0, 0, 0] == 99 and ring._arrays['image'][100].max() == 0\n"
        "for array in ring._arrays.values():\n"
        "    while array.base is not None and not isinstance(array.base, memoryview): array = array.base\n"
        "    assert isinstance(array.base, memoryview) and isinstance(array.base.obj, mmap.mmap), 'heap-backed'\n"
        "print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) // 1024)\n"
    )
    grown_mb = int(
        subprocess.run(
            [sys.executable, "-c", script],
            capture_output=True,
            text=True,
            check=True,
            cwd=pathlib.Path(__file__).resolve().parents[1],
        ).stdout
    )
    assert grown_mb < 100, grown_mb


def test_lazy_zeros_is_a_writable_zero_array_of_the_shape_and_dtype():
    array = replay_lib.lazy_zeros((3, 4, 2), np.float32)
    assert array.shape == (3, 4, 2) and array.dtype == np.float32 and not array.any()
    array[1, 2] = 5.0
    assert array.sum() == 10.0 and replay_lib.lazy_zeros((0, 4), np.uint8).shape == (0, 4)


def test_episode_batch_is_one_sequence_without_the_episode_only_keys():
    episode = {
        "reward": np.arange(5, dtype=np.float32),
        "plan_replan": np.ones(5, bool),
        "image": np.zeros((5, 2, 2, 3), np.uint8),
    }
    batch = replay_lib.episode_batch(episode)
    assert set(batch) == {"reward", "image"} and batch["image"].shape == (1, 5, 2, 2, 3)
    assert batch["reward"].tolist() == [[0, 1, 2, 3, 4]]
