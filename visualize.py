"""Looking inside a run: open-loop predictions, plans, episodes and maze maps as frames.

Pure functions turn arrays into pictures: videos are ``uint8 [T, H, W, 3]``, images
``uint8 [H, W, 3]``; batches are batch-major ``[B, T, ...]`` as the training batches. Drawing is
numpy plus Pillow (``ImageDraw`` for lines and labels); no matplotlib.

:func:`collect` builds every picture from an agent, a replay batch and a finished episode;
:func:`log` writes them to a :class:`logs.Logger` (TensorBoard: videos as animated GIFs, images
as PNGs); ``scripts/render_videos.py`` writes the same as GIF/PNG files. What each tag shows:

* ``openloop/<key>`` (every image key the decoder reconstructs): ``video_batch`` replayed
  sequences side by side; rows truth / prediction / error ``(pred - truth + 1) / 2`` (grey = no
  error). The first :data:`CONTEXT` steps are observed (reconstructions), the rest imagined from
  the recorded actions alone (``models.WorldModel.open_loop``), as DreamerV3's ``openl_*``.
* ``plan/candidates``: from a replayed posterior, the planner's own candidate rollout (the run's
  ``plan_choices``, ``plan_max_horizon``, score weights and entropy source, the task actor);
  the decoded frames of the chosen (best-scoring) candidate beside the lowest-scoring one, with
  their per-step predicted reward and entropy under them (one y-scale for both columns).
* ``episode/video``: the latest finished training episode (image keys side by side, its first
  :data:`EPISODE_FRAMES` steps), with an orange border on the steps where the planner replanned
  and the prior entropy as a curve under it.
* ``episode/prior_entropy``: H(p(z_t | h_t)) of the world model filtering that episode, per step
  (replans as ticks along the bottom).
* ``episode/first_visit`` (the maze's ``map`` key): the map cells the episode visited, coloured by
  the step of their first visit (dark purple early, yellow late; black never).
"""

from __future__ import annotations

import contextlib
from typing import Mapping

import numpy as np
import torch

from envs import maze_layout
from planner.candidates import CandidateRollout

CONTEXT = 5  # observed steps before the open-loop prediction starts (DreamerV3's value)
EPISODE_FRAMES = 256  # the episode video shows at most this many steps from the start (GIF size)
MIN_WIDTH = 96  # plan and episode frames are upscaled (nearest) to at least this width
REPLAN_KEY = "plan_replan"  # per-step flag in a planning run's episode files (replay.EPISODE_ONLY_KEYS)
REPLAN_COLOUR = (255, 150, 0)
BORDER = 2
FPS = 10.0

# A few anchor colours of matplotlib's viridis (0 -> 1), linearly interpolated.
_VIRIDIS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], np.float64)


# --------------------------------------------------------------------------- pure functions


def to_uint8(images: np.ndarray) -> np.ndarray:
    """Floats in [0, 1] (or uint8) -> uint8, clipped; one channel becomes three."""
    images = np.asarray(images)
    if images.dtype != np.uint8:
        images = (np.clip(images, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if images.shape[-1] == 1:
        images = np.repeat(images, 3, -1)
    return images


def upscale(images: np.ndarray, factor: int) -> np.ndarray:
    """Nearest-neighbour upscaling of ``[..., H, W, C]`` by an integer factor."""
    if factor <= 1:
        return images
    return np.repeat(np.repeat(images, factor, -3), factor, -2)


def openloop_grid(truth: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """``truth, pred: [B, T, H, W, C]`` in [0, 1] -> video ``uint8 [T, 3H, B*W, 3]``: rows truth,
    prediction and error ``(pred - truth + 1) / 2``, the batch side by side (dreamerv3-torch's
    ``video_pred`` layout)."""
    truth, pred = np.asarray(truth, np.float32), np.asarray(pred, np.float32)
    if truth.shape != pred.shape or truth.ndim != 5:
        raise ValueError(
            f"openloop_grid needs truth and pred of one shape [B, T, H, W, C], got {truth.shape} and {pred.shape}"
        )
    error = (pred - truth + 1.0) / 2.0
    grid = np.concatenate([truth, pred, error], 2)  # [B, T, 3H, W, C]
    B, T, H3, W, C = grid.shape
    grid = grid.transpose(1, 2, 0, 3, 4).reshape(T, H3, B * W, C)
    return to_uint8(grid)


def mark_frames(
    frames: np.ndarray, marked: np.ndarray, colour=REPLAN_COLOUR, width: int = BORDER, unmarked=(40, 40, 40)
) -> np.ndarray:
    """Pad every frame of ``[T, H, W, 3]`` by a ``width``-pixel border: ``colour`` where
    ``marked[t]``, ``unmarked`` elsewhere -> ``[T, H + 2 width, W + 2 width, 3]``."""
    frames = np.asarray(frames)
    T, H, W, _ = frames.shape
    out = np.empty((T, H + 2 * width, W + 2 * width, 3), np.uint8)
    out[:] = np.where(
        np.asarray(marked, bool)[:, None, None, None], np.array(colour, np.uint8), np.array(unmarked, np.uint8)
    )
    out[:, width : width + H, width : width + W] = frames
    return out


def _font():
    from PIL import ImageFont

    return ImageFont.load_default()


def text_bar(text: str, width: int, height: int = 12, colour=(230, 230, 230), background=(20, 20, 20)) -> np.ndarray:
    """A ``[height, width, 3]`` strip with ``text`` at its left."""
    from PIL import Image, ImageDraw

    image = Image.new("RGB", (width, height), background)
    ImageDraw.Draw(image).text((2, 0), text, fill=colour, font=_font())
    return np.asarray(image)


def _x_positions(count: int, width: int, margin: int = 1) -> np.ndarray:
    return np.round(margin + np.arange(count) * (width - 1 - 2 * margin) / max(1, count - 1)).astype(int)


def curve_strip(
    values: np.ndarray,
    width: int,
    height: int,
    low: float,
    high: float,
    colour,
    label: str = "",
    background=(20, 20, 20),
) -> np.ndarray:
    """A small line chart ``[height, width, 3]`` of ``values [T]`` on the y-range [low, high]."""
    from PIL import Image, ImageDraw

    values = np.asarray(values, np.float64)
    image = Image.new("RGB", (width, height), background)
    draw = ImageDraw.Draw(image)
    span = max(high - low, 1e-8)
    xs = _x_positions(len(values), width)
    ys = np.round((height - 2) - (values - low) / span * (height - 4)).astype(int)
    points = list(zip(xs.tolist(), ys.tolist()))
    if len(points) > 1:
        draw.line(points, fill=tuple(colour), width=1)
    for point in points:
        draw.point(point, fill=tuple(colour))
    if label:
        draw.text((2, 0), label, fill=(160, 160, 160), font=_font())
    return np.asarray(image).copy()


def with_cursor(strip: np.ndarray, count: int, colour=(255, 255, 255)) -> np.ndarray:
    """``strip [h, w, 3]`` -> ``[count, h, w, 3]``: frame t has a vertical cursor at step t."""
    frames = np.repeat(strip[None], count, 0)
    for t, x in enumerate(_x_positions(count, strip.shape[1])):
        frames[t, :, x] = colour
    return frames


def line_plot(
    values: np.ndarray,
    width: int = 360,
    height: int = 180,
    title: str = "",
    marks: np.ndarray | None = None,
    colour=(31, 119, 180),
) -> np.ndarray:
    """A line plot ``uint8 [height, width, 3]`` of ``values [T]`` against the step, with the title,
    the y-range and the step count written on it; ``marks [T]`` (bool) become ticks at the bottom."""
    from PIL import Image, ImageDraw

    values = np.asarray(values, np.float64)
    image = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(image)
    font = _font()
    left, right, top, bottom = 44, width - 8, 16, height - 22
    draw.rectangle([left, top, right, bottom], outline=(0, 0, 0))
    low, high = (float(values.min()), float(values.max())) if len(values) else (0.0, 1.0)
    if high - low < 1e-8:
        low, high = low - 0.5, high + 0.5
    if len(values):
        xs = left + 1 + np.arange(len(values)) * (right - left - 2) / max(1, len(values) - 1)
        ys = bottom - 1 - (values - low) / (high - low) * (bottom - top - 2)
        if marks is not None:
            for x in xs[np.asarray(marks, bool)[: len(xs)]]:
                draw.line([(x, bottom - 4), (x, bottom)], fill=REPLAN_COLOUR)
        if len(values) > 1:
            draw.line(list(zip(xs.tolist(), ys.tolist())), fill=colour, width=1)
        else:
            draw.point((float(xs[0]), float(ys[0])), fill=colour)
    draw.text((left, 2), title, fill=(0, 0, 0), font=font)
    draw.text((2, top - 2), f"{high:.3g}", fill=(0, 0, 0), font=font)
    draw.text((2, bottom - 10), f"{low:.3g}", fill=(0, 0, 0), font=font)
    draw.text((left, bottom + 4), "0", fill=(0, 0, 0), font=font)
    draw.text((right - 40, bottom + 4), f"step {max(0, len(values) - 1)}", fill=(0, 0, 0), font=font)
    return np.asarray(image).copy()


def colormap(fraction: np.ndarray) -> np.ndarray:
    """Viridis-like colours ``uint8 [..., 3]`` for ``fraction`` in [0, 1] (0 dark purple, 1 yellow)."""
    position = np.clip(np.asarray(fraction, np.float64), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    low = np.minimum(np.floor(position).astype(int), len(_VIRIDIS) - 2)
    mix = (position - low)[..., None]
    return np.round(_VIRIDIS[low] * (1.0 - mix) + _VIRIDIS[low + 1] * mix).astype(np.uint8)


def first_visit_steps(maps: np.ndarray) -> np.ndarray:
    """The maze's ``map`` observations of an episode ``uint8 [T, H, W, 3]`` -> ``int [H, W]``: the
    first step at which each map cell was visited, -1 where never.

    A map cell counts as visited at step t when it is white (``VISITED_COLOUR``: visited cells stay
    white) or under the agent's marker (``AGENT_COLOUR``, drawn over the cells the step just
    marked). Cells under the heading line show their colour again one step later."""
    maps = np.asarray(maps)
    visited = (maps == np.array(maze_layout.VISITED_COLOUR, np.uint8)).all(-1) | (
        maps == np.array(maze_layout.AGENT_COLOUR, np.uint8)
    ).all(-1)
    return np.where(visited.any(0), visited.argmax(0), -1).astype(np.int64)


def first_visit_image(first: np.ndarray, steps: int, scale: int = 1) -> np.ndarray:
    """``first [H, W]`` (from :func:`first_visit_steps`) -> ``uint8 [H*scale, W*scale, 3]``: a cell
    first visited at step t gets ``colormap(t / (steps - 1))``, a never-visited one black."""
    first = np.asarray(first)
    image = colormap(first / max(1, steps - 1))
    image[first < 0] = 0
    return upscale(image, scale)


def colour_bar(width: int, steps: int, height: int = 26) -> np.ndarray:
    """A legend ``[height, width, 3]`` for :func:`first_visit_image`: the colours from step 0 to
    ``steps - 1``, labelled at both ends."""
    from PIL import Image, ImageDraw

    bar = np.repeat(colormap(np.linspace(0.0, 1.0, width))[None], 10, 0)
    image = Image.new("RGB", (width, height), (255, 255, 255))
    image.paste(Image.fromarray(bar), (0, 0))
    draw = ImageDraw.Draw(image)
    draw.text((1, 12), "step 0", fill=(0, 0, 0), font=_font())
    draw.text((max(0, width - 48), 12), f"{max(0, steps - 1)}", fill=(0, 0, 0), font=_font())
    return np.asarray(image).copy()


def _scale_for(width: int) -> int:
    return max(1, -(-MIN_WIDTH // max(1, width)))


VIEW_WIDTH = 256  # a GIF a person looks at (scripts/evaluate.py --video) is at least this wide


def viewable(frames: np.ndarray, width: int = VIEW_WIDTH) -> np.ndarray:
    """``uint8 [T, H, W, 3]`` scaled up, nearest-neighbour, by the smallest integer factor that makes
    them at least ``width`` wide (a 64 x 32 maze frame is too small to look at); wider frames unchanged."""
    return upscale(frames, max(1, -(-width // max(1, frames.shape[2]))))


def _stack_rows(rows: list[np.ndarray], axis: int) -> np.ndarray:
    """Concatenate ``[T, h, w, 3]`` blocks along ``axis`` (1 = vertical, 2 = side by side), padding
    the other spatial axis with black."""
    other = 2 if axis == 1 else 1
    size = max(r.shape[other] for r in rows)
    padded = []
    for r in rows:
        pad = [(0, 0)] * 4
        pad[other] = (0, size - r.shape[other])
        padded.append(np.pad(r, pad))
    return np.concatenate(padded, axis)


def plan_frames(
    frames: Mapping[str, np.ndarray],
    rewards: np.ndarray,
    entropies: np.ndarray,
    scores: np.ndarray,
    names=("best", "worst"),
) -> np.ndarray:
    """Two candidates side by side -> video ``uint8 [H, ...]``.

    ``frames[key] [2, H, h, w, 3]`` in [0, 1] (candidate, step), ``rewards, entropies [2, H]`` and
    ``scores [2]``. Each column: a label with the candidate's score, its decoded frames (every key,
    stacked), then its reward and entropy curves with a cursor at the current step; the curves of
    both columns share one y-range per quantity."""
    keys = list(frames)
    steps = frames[keys[0]].shape[1]
    scale = _scale_for(frames[keys[0]].shape[3])
    r_low, r_high = float(np.min(rewards)), float(np.max(rewards))
    e_low, e_high = float(np.min(entropies)), float(np.max(entropies))
    columns = []
    for i, name in enumerate(names):
        images = [upscale(to_uint8(frames[k][i]), scale) for k in keys]
        width = images[0].shape[2]
        label = np.repeat(text_bar(f"{name} {float(scores[i]):.3g}", width)[None], steps, 0)
        reward = with_cursor(curve_strip(rewards[i], width, 28, r_low, r_high, (80, 200, 120), "reward"), steps)
        entropy = with_cursor(curve_strip(entropies[i], width, 28, e_low, e_high, (100, 160, 255), "entropy"), steps)
        columns.append(_stack_rows([label, *images, reward, entropy], 1))
    gap = np.full((steps, columns[0].shape[1], 2, 3), 255, np.uint8)
    return _stack_rows([columns[0], gap, columns[1]], 2)


def episode_frames(
    episode: Mapping[str, np.ndarray],
    keys: list[str],
    entropy: np.ndarray | None = None,
    replans: np.ndarray | None = None,
    max_frames: int | None = EPISODE_FRAMES,
) -> np.ndarray:
    """An episode's observations -> video ``uint8 [T', ...]`` (``T' = min(T, max_frames)``; None:
    all): the image ``keys`` side by side, upscaled, each step framed by an orange border where
    ``replans[t]`` (the planner replanned at that observation), and the prior entropy ``[T]`` as a
    curve with a cursor under them."""
    length = len(episode[keys[0]])
    count = length if not max_frames else min(length, int(max_frames))
    scale = _scale_for(episode[keys[0]].shape[2])
    images = _stack_rows([upscale(to_uint8(episode[k][:count]), scale) for k in keys], 2)
    marked = np.zeros(count, bool) if replans is None else np.asarray(replans[:count], bool)
    video = mark_frames(images, marked)
    if entropy is not None:
        shown = np.asarray(entropy[:count], np.float64)
        strip = curve_strip(
            shown, video.shape[2], 28, float(shown.min()), float(shown.max()), (100, 160, 255), "prior entropy"
        )
        video = _stack_rows([video, with_cursor(strip, count)], 1)
    return video


# --------------------------------------------------------------------------- from an agent


def image_keys(agent) -> list[str]:
    """The observation keys the decoder reconstructs as images."""
    return list(agent.world_model.heads["decoder"].cnn_shapes)


@contextlib.contextmanager
def preserved_rng(device: torch.device):
    """Sampling inside (open-loop priors, candidate actions) leaves torch's RNG as it was, so a run
    logs the same losses with videos on or off."""
    devices = (
        [device.index if device.index is not None else torch.cuda.current_device()] if device.type == "cuda" else []
    )
    with torch.random.fork_rng(devices=devices):
        yield


@torch.no_grad()
def open_loop_videos(agent, batch: Mapping[str, np.ndarray], context: int = CONTEXT) -> dict[str, np.ndarray]:
    """``batch {key: [B, T, ...]}`` (replayed) -> ``{key: video [T, 3H, B*W, 3]}`` per image key."""
    wm = agent.world_model
    data = wm.preprocess(agent.to_tensors(batch))
    context = min(context, data["action"].shape[1] - 1)
    predicted = wm.open_loop(data, context)
    return {
        key: openloop_grid(data[key].float().cpu().numpy(), predicted[key].float().cpu().numpy())
        for key in image_keys(agent)
    }


@torch.no_grad()
def posterior(agent, sequence: Mapping[str, np.ndarray]) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """Filter one replayed sequence ``{key: [T, ...]}`` -> ``(posterior, prior)`` states ``[1, T]``.
    The encoder runs in chunks of 256 steps (a 4096-step maze episode in one batch needs GBs)."""
    wm = agent.world_model
    needed = [*agent.obs_shapes, "action", "is_first"]
    data = wm.preprocess(agent.to_tensors({k: np.asarray(sequence[k])[None] for k in needed}))
    length = data["action"].shape[1]
    embed = torch.cat([wm.encoder({k: v[:, s : s + 256] for k, v in data.items()}) for s in range(0, length, 256)], 1)
    return wm.rssm.observe(embed, data["action"], data["is_first"])


@torch.no_grad()
def plan_video(agent, config, sequence: Mapping[str, np.ndarray], start_step: int | None = None) -> np.ndarray:
    """The planner's candidates from the posterior at ``start_step`` (default: the last) of one
    replayed sequence ``{key: [T, ...]}``: best and lowest-scoring candidate -> video ``[H, ...]``."""
    wm = agent.world_model
    post, _ = posterior(agent, sequence)
    t = post["deter"].shape[1] - 1 if start_step is None else int(start_step)
    start = {k: v[:, t] for k, v in post.items()}
    # The planner's own rollout (its N, H and score weights; its buffers are reused: the planner
    # copied its current plan out of them when it made it), scored as Dreamer.plan scores it: the
    # entropy source (None: H(p(z|h)); plan_entropy_source head: the entropy head) and, where the
    # agent has one, the novelty term.
    rollout = (
        agent.planner.rollout
        if agent.planner is not None
        else CandidateRollout(
            config.plan_choices,
            config.plan_max_horizon,
            config.plan_reward_weight,
            config.plan_entropy_weight,
            cuda_graph=False,
        )
    )
    extra = {"novelty_fn": agent._novelty_fn} if getattr(agent, "_novelty_fn", None) is not None else {}
    result = rollout(
        wm.rssm, wm.heads["reward"], agent.behavior.actor, start, getattr(agent, "_entropy_fn", None), **extra
    )
    scores = result.scores.clone()
    pick = torch.stack([result.best.clone(), scores.argmin()])
    feats = result.feats.index_select(1, pick).clone().transpose(0, 1)  # [2, H, F]
    decoded = wm.heads["decoder"](feats)
    frames = {key: decoded[key].mode().float().cpu().numpy() for key in image_keys(agent)}
    take = lambda x: x.index_select(1, pick).clone().transpose(0, 1).float().cpu().numpy()  # [2, H]
    return plan_frames(frames, take(result.rewards), take(result.entropies), scores[pick].cpu().numpy())


@torch.no_grad()
def episode_visuals(
    agent, episode: Mapping[str, np.ndarray], max_frames: int | None = EPISODE_FRAMES
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """A finished episode -> ``(videos, images)``: ``episode/video``, ``episode/prior_entropy`` and,
    with a ``map`` key, ``episode/first_visit``."""
    _, prior = posterior(agent, episode)
    entropy = agent.world_model.rssm.get_dist(prior).entropy()[0].float().cpu().numpy()
    replans = episode.get(REPLAN_KEY)
    keys = [k for k in image_keys(agent) if k in episode]
    videos, images = {}, {}
    if keys:
        videos["episode/video"] = episode_frames(episode, keys, entropy, replans, max_frames)
    title = "prior entropy H(p(z|h)) per step" + (" (ticks: replans)" if replans is not None else "")
    images["episode/prior_entropy"] = line_plot(entropy, title=title, marks=replans)
    if "map" in episode:
        steps = len(episode["map"])
        first = first_visit_steps(episode["map"])
        scale = max(1, 192 // first.shape[1])
        picture = first_visit_image(first, steps, scale)
        images["episode/first_visit"] = np.concatenate([picture, colour_bar(picture.shape[1], steps)], 0)
    return videos, images


def collect(
    agent,
    config,
    batch: Mapping[str, np.ndarray] | None,
    episode: Mapping[str, np.ndarray] | None,
    max_frames: int | None = EPISODE_FRAMES,
) -> dict[str, dict[str, np.ndarray]]:
    """Every picture -> ``{"videos": {tag: [T, H, W, 3]}, "images": {tag: [H, W, 3]}}``.

    ``batch``: replayed sequences ``{key: [B, T, ...]}`` for the open-loop videos; its first
    sequence's last posterior starts the plan video (only with ``use_plan``). ``episode``: a
    finished episode for the ``episode/*`` tags (None: none yet), its video cut to ``max_frames``
    steps (None: all). Torch's RNG is left untouched."""
    videos: dict[str, np.ndarray] = {}
    images: dict[str, np.ndarray] = {}
    with preserved_rng(agent.device):
        if batch is not None and image_keys(agent):  # vector-only tasks: the episode plot only
            videos.update({f"openloop/{k}": v for k, v in open_loop_videos(agent, batch).items()})
            if agent.planner is not None:
                videos["plan/candidates"] = plan_video(agent, config, {k: v[0] for k, v in batch.items()})
        if episode is not None:
            more_videos, more_images = episode_visuals(agent, episode, max_frames)
            videos.update(more_videos)
            images.update(more_images)
    return {"videos": videos, "images": images}


def log(logger, step: int, visuals: Mapping[str, Mapping[str, np.ndarray]], fps: float = FPS) -> None:
    """Write :func:`collect`'s output to a :class:`logs.Logger` at ``step`` (frames)."""
    for tag, frames in visuals["videos"].items():
        logger.video(tag, frames, step, fps)
    for tag, image in visuals["images"].items():
        logger.image(tag, image, step)
    logger.flush()


def log_run(logger, step: int, agent, config, batch, episode) -> None:
    """The loop's hook: :func:`collect` then :func:`log`."""
    log(logger, step, collect(agent, config, batch, episode))
