"""visualize.py: the frame layouts and the first-visit map as pure functions, the Logger's videos and
images in TensorBoard, and a tiny maze run that logs every tag (then scripts/render_videos.py on it)."""

import io
import json
import pathlib
import sys

import numpy as np
import pytest

import dreamer
import replay as replay_lib
import tools
import visualize
from envs import maze_layout

ROOT = pathlib.Path(__file__).resolve().parents[1]


def read_images(logdir) -> dict[str, list]:
    """``{tag: [(step, width, height, frames [T, H, W, 3])]}`` from a logdir's TensorBoard events."""
    from PIL import Image, ImageSequence
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    accumulator = EventAccumulator(str(logdir), size_guidance={"images": 0})
    accumulator.Reload()
    out = {}
    for tag in accumulator.Tags()["images"]:
        out[tag] = []
        for event in accumulator.Images(tag):
            image = Image.open(io.BytesIO(event.encoded_image_string))
            frames = np.stack([np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(image)])
            out[tag].append((event.step, event.width, event.height, frames))
    return out


def gif_frames(path) -> np.ndarray:
    from PIL import Image, ImageSequence

    return np.stack([np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(Image.open(path))])


# --------------------------------------------------------------------------- pure functions


def test_openloop_grid_stacks_truth_prediction_error_with_the_batch_side_by_side():
    B, T, H, W = 2, 3, 2, 2
    truth = np.zeros((B, T, H, W, 3), np.float32)
    pred = np.zeros((B, T, H, W, 3), np.float32)
    truth[0], truth[1] = 0.2, 0.6  # per sequence
    pred[0], pred[1] = 0.4, 0.0
    pred[1, 2] = 1.0  # the last step of sequence 1
    grid = visualize.openloop_grid(truth, pred)
    assert grid.shape == (T, 3 * H, B * W, 3) and grid.dtype == np.uint8
    u8 = lambda v: int(np.clip(v, 0, 1) * 255 + 0.5)
    for t in range(T):
        for b in range(B):
            cols = slice(b * W, (b + 1) * W)
            assert (grid[t, 0:H, cols] == u8(truth[b, t, 0, 0, 0])).all()  # row 1: truth
            assert (grid[t, H : 2 * H, cols] == u8(pred[b, t, 0, 0, 0])).all()  # row 2: prediction
            error = (pred[b, t, 0, 0, 0] - truth[b, t, 0, 0, 0] + 1) / 2
            assert (grid[t, 2 * H : 3 * H, cols] == u8(error)).all()  # row 3: error, 0.5 = none
    assert grid[0, 2 * H, 0, 0] == u8(0.6) and grid[0, 2 * H, W, 0] == u8(0.2)
    with pytest.raises(ValueError, match="one shape"):
        visualize.openloop_grid(truth, pred[:, :2])


def test_mark_frames_borders_only_the_marked_steps():
    frames = np.full((3, 4, 5, 3), 7, np.uint8)
    out = visualize.mark_frames(frames, np.array([1, 0, 1]), colour=(255, 150, 0), width=2)
    assert out.shape == (3, 8, 9, 3)
    assert (out[:, 2:6, 2:7] == 7).all()  # the frames themselves untouched
    assert (out[0, 0, 0] == (255, 150, 0)).all() and (out[2, -1, -1] == (255, 150, 0)).all()
    assert not (out[1, 0, 0] == (255, 150, 0)).all()


def trajectory_maps(path, shape=(4, 5), heading=(3, 4)) -> np.ndarray:
    """Map observations of a hand-built walk over map cells: visited white, the agent red, a green
    heading pixel on a cell never visited."""
    maps, visited = [], np.zeros(shape, bool)
    for cell in path:
        visited[cell] = True
        frame = np.zeros((*shape, 3), np.uint8)
        frame[visited] = maze_layout.VISITED_COLOUR
        frame[cell] = maze_layout.AGENT_COLOUR
        frame[heading] = maze_layout.HEADING_COLOUR
        maps.append(frame)
    return np.stack(maps)


def test_first_visit_steps_and_colouring_of_a_hand_built_walk():
    path = [(0, 0), (0, 1), (0, 2), (1, 2), (0, 1), (0, 0)]  # out, then back the same way
    first = visualize.first_visit_steps(trajectory_maps(path))
    expected = np.full((4, 5), -1)
    expected[0, 0], expected[0, 1], expected[0, 2], expected[1, 2] = 0, 1, 2, 3
    np.testing.assert_array_equal(first, expected)  # revisits keep the first step; heading not a visit

    image = visualize.first_visit_image(first, steps=len(path), scale=3)
    assert image.shape == (12, 15, 3) and image.dtype == np.uint8
    at = lambda r, c: image[3 * r + 1, 3 * c + 1]
    np.testing.assert_array_equal(at(0, 0), visualize._VIRIDIS[0])  # step 0: the first colour
    # step 1 of 0..5: 0.2 of the way, 0.8 between the table's colours 0 and 1, rounded
    np.testing.assert_array_equal(at(0, 1), [61, 66, 128])  # 0.2 * (68, 1, 84) + 0.8 * (59, 82, 139)
    # step 3: 0.6 of the way, 0.4 between colours 2 and 3
    np.testing.assert_array_equal(at(1, 2), [57, 167, 123])  # 0.6 * (33, 145, 140) + 0.4 * (94, 201, 98)
    assert (at(3, 4) == 0).all() and (at(2, 0) == 0).all()  # never visited: black
    np.testing.assert_array_equal(visualize.colormap(1.0), visualize._VIRIDIS[-1])  # the last step: yellow
    # the colours get lighter along the walk (viridis' luminance rises)
    luminance = [at(*cell).astype(int).sum() for cell in path[:4]]
    assert luminance == sorted(luminance) and len(set(luminance)) == 4


def test_plan_and_episode_frames_have_one_frame_per_step():
    H, h = 4, 32
    frames = {"image": np.random.default_rng(0).uniform(size=(2, H, h, h, 3)), "map": np.zeros((2, H, h, h, 3))}
    video = visualize.plan_frames(frames, np.arange(2 * H).reshape(2, H), np.ones((2, H)), np.array([3.0, 1.0]))
    scale = 3  # 32-pixel frames upscaled to at least MIN_WIDTH 96
    assert video.shape[0] == H and video.shape[2] == 2 * h * scale + 2
    assert video.shape[1] == 12 + 2 * h * scale + 2 * 28  # label, two keys, two curves
    episode = {"image": np.zeros((10, h, h, 3), np.uint8), "map": np.zeros((10, h, h, 3), np.uint8)}
    replans = np.array([1, 0, 0, 1, 0, 0, 0, 0, 1, 0], np.float32)
    video = visualize.episode_frames(episode, ["image", "map"], np.linspace(0, 1, 10), replans, max_frames=6)
    assert video.shape == (6, h * scale + 2 * visualize.BORDER + 28, 2 * h * scale + 2 * visualize.BORDER, 3)
    assert [tuple(f[0, 0]) == visualize.REPLAN_COLOUR for f in video] == [True, False, False, True, False, False]
    plot = visualize.line_plot(np.sin(np.arange(50)), marks=np.arange(50) % 7 == 0)
    assert plot.shape == (180, 360, 3) and plot.dtype == np.uint8


def test_replay_leaves_episode_only_keys_out():
    assert visualize.REPLAN_KEY in replay_lib.EPISODE_ONLY_KEYS
    replay = replay_lib.Replay(10)
    steps = [{"obs": np.float32(t), "reward": np.float32(0), visualize.REPLAN_KEY: np.float32(t % 2)} for t in range(3)]
    episode = dreamer.stack_episode(steps)
    assert episode[visualize.REPLAN_KEY].tolist() == [0, 1, 0]
    replay.add_episode(episode)
    replay.add({"obs": np.float32(3), "reward": np.float32(0)})  # a step without the flag fits too
    assert set(replay.sample(2, 2, np.random.default_rng(0))) == {"obs", "reward"}
    # Steps where the planner did not act (prefill, the last observation) count as no replan.
    mixed = dreamer.stack_episode([{"reward": np.float32(0)}, {"reward": np.float32(0), visualize.REPLAN_KEY: 1.0}])
    assert mixed[visualize.REPLAN_KEY].tolist() == [0, 1]
    assert visualize.REPLAN_KEY not in dreamer.stack_episode([{"reward": np.float32(0)}])


def test_logger_writes_videos_and_images_to_tensorboard_only(tmp_path):
    logger = tools.Logger(tmp_path)
    video = np.zeros((5, 8, 12, 3), np.uint8)
    video[:, :, :6] = (255, 0, 0)
    video[np.arange(5), :, 6 + np.arange(5)] = 255  # a moving white column
    logger.video("openloop/image", video, 7)
    logger.image("episode/prior_entropy", np.full((6, 4, 3), 200, np.uint8), 7)
    logger.write(7, {"loss": 1.0})
    logger.close()
    images = read_images(tmp_path)
    ((step, width, height, frames),) = images["openloop/image"]
    assert (step, width, height, frames.shape) == (7, 12, 8, (5, 8, 12, 3))
    np.testing.assert_array_equal(frames, video)  # lossless for a few colours
    ((step, width, height, frames),) = images["episode/prior_entropy"]
    assert (step, width, height) == (7, 4, 6) and (frames == 200).all()
    lines = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert lines == [{"step": 7, "loss": 1.0}]  # the jsonl stays scalars-only
    with pytest.raises(ValueError, match="uint8 frames"):
        tools.encode_gif(np.zeros((2, 4, 4), np.uint8))


# --------------------------------------------------------------------------- end to end


@pytest.mark.slow
def test_tiny_maze_run_logs_every_video_and_image_and_render_videos_writes_them(tmp_path):
    logdir = tmp_path / "run"
    # Episodes of 30 steps: the first random (prefill), the second planned; videos at steps 30 and 60.
    argv = [
        "--logdir",
        str(logdir),
        "--time_limit",
        "30",
        "--prefill",
        "30",
        "--steps",
        "60",
        "--log_every",
        "30",
        "--video_every",
        "30",
        "--video_batch",
        "2",
        "--device",
        "cpu",
    ]
    config = tools.load_config(["maze", "tiny"], argv)
    dreamer.train(config)
    images = read_images(logdir)
    expected = {
        "openloop/image",
        "openloop/map",
        "plan/candidates",
        "episode/video",
        "episode/prior_entropy",
        "episode/first_visit",
    }
    assert expected <= set(images), sorted(images)
    assert [e[0] for e in images["openloop/image"]] == [30, 60]
    size = config.size[0]
    for key in ("image", "map"):
        step, width, height, frames = images[f"openloop/{key}"][-1]
        assert frames.shape == (config.batch_length, 3 * size, 2 * size, 3)  # truth/pred/error, 2 sequences
    assert size == 64
    scale = 2  # 64-pixel frames upscaled to at least MIN_WIDTH 96
    _, width, height, frames = images["plan/candidates"][-1]
    assert frames.shape[0] == config.plan_max_horizon and width == 2 * size * scale + 2
    assert height == 12 + 2 * size * scale + 2 * 28

    # The planned episode: its file holds the per-step replans, and the video frames them in orange.
    newest = replay_lib.load_episodes(logdir / "train_eps")[-1]
    replans = newest[visualize.REPLAN_KEY].astype(bool)
    assert len(replans) == 31 and replans[0] and not replans[-1] and 0 < replans.sum() < 31
    step, width, height, frames = images["episode/video"][-1]
    assert step == 60 and frames.shape[0] == 31
    assert width == 2 * size * scale + 2 * visualize.BORDER
    border = frames[:, 0, 0].astype(int)
    orange = np.abs(border - np.array(visualize.REPLAN_COLOUR)).sum(-1) < 40
    np.testing.assert_array_equal(orange, replans)
    _, width, height, _ = images["episode/prior_entropy"][-1]
    assert (width, height) == (360, 180)
    _, width, height, picture = images["episode/first_visit"][-1]
    assert width == size * max(1, 192 // size) and picture[0].shape == (height, width, 3)
    assert not any(
        k.startswith(("openloop", "plan/", "episode/"))
        for line in (logdir / "metrics.jsonl").read_text().splitlines()
        for k in json.loads(line)
    )

    # scripts/render_videos.py writes the same pictures as files from the finished run.
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import render_videos
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    out = tmp_path / "videos"
    assert render_videos.main([str(logdir), "--out", str(out), "--batch", "3"]) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {
        "openloop_image.gif",
        "openloop_map.gif",
        "plan_candidates.gif",
        "episode_video.gif",
        "episode_prior_entropy.png",
        "episode_first_visit.png",
    }
    assert gif_frames(out / "openloop_image.gif").shape == (config.batch_length, 3 * size, 3 * size, 3)
    assert gif_frames(out / "episode_video.gif").shape[0] == 31
    assert gif_frames(out / "plan_candidates.gif").shape[0] == config.plan_max_horizon
    assert render_videos.main([str(tmp_path / "nothing"), "--out", str(out)]) == 2

    # The videos sample from a replay rng of their own and leave torch's RNG as it was: the same
    # seeded run without them logs the same losses.
    quiet = tmp_path / "no_videos"
    dreamer.train(tools.load_config(["maze", "tiny"], [*argv[2:], "--logdir", str(quiet), "--video_every", "0"]))
    assert not read_images(quiet)
    losses = lambda d: [
        (m["step"], m.get("model_loss"), m.get("actor_loss"), m.get("plan_replans"))
        for m in map(json.loads, (d / "metrics.jsonl").read_text().splitlines())
    ]
    assert any(model_loss is not None for _, model_loss, _, _ in losses(logdir))  # there were losses to compare
    assert losses(quiet) == losses(logdir)
