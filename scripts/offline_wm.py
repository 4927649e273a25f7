"""Train the world model alone on a fixed replay, and measure what it represents on held-out episodes.

A world-model lever (latent size, CNN depth, KL scales, learning rate, batch shape) can be measured
here in minutes, apart from behaviour: no environment steps, no actor or critic, the same episodes
for every setting. The episodes come from a run's ``train_eps`` (for example a sizing run of
``results/cpu/sizing.md``); the config is built as ``dreamer.py`` builds it::

    python scripts/offline_wm.py --replay runs/sizing/s6_score_at_draw/train_eps \\
        --updates 2000 --out /tmp/wm_base.jsonl --configs maze maze_cpu no_plan [--dyn_discrete 32]

The newest ``--holdout`` episodes are never trained on; the others fill the replay whole
(``dataset_size`` is not used). Before training, every ``--eval-updates`` updates and after the
last, the open-loop error of ``scripts/diagnose.py`` is measured on the same ``--windows``
windows of them: per image key, the model's MSE per pixel and the repeat-last-frame baseline's,
at the first imagined step and averaged over all of them, and the reconstruction of the observed
steps. A model that does not reconstruct the frame at the first imagined step better than
repeating the last one cannot beat that baseline later, however good its dynamics.

Writes one JSON object per evaluation to ``--out`` (``update``, ``seconds`` of training so far,
``nonfinite_updates`` so far (optimiser steps skipped for a non-finite gradient), the training
batches' mean losses since the previous evaluation (``model_loss``, ``<key>_loss``, ``kl``, ...),
and on the held-out windows ``<key>_model``, ``<key>_repeat_last``, ``<key>_model_step1``,
``<key>_repeat_last_step1``, ``<key>_reconstruction`` and ``heldout_kl``) and prints a table of them.
The evaluation draws its latent samples from a generator of its own (seeded), so how often it runs
does not change the training. The replay is only read (damaged files are set aside, as in training).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np
import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import dreamer  # noqa: E402
import replay as replay_lib  # noqa: E402
import tools  # noqa: E402
from diagnose import open_loop_error  # noqa: E402

TRAINING_METRICS = ("model_loss", "reward_loss", "cont_loss", "kl", "prior_entropy", "model_grad_norm")


def parse_args(argv):
    parser = argparse.ArgumentParser(
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Any config key can be set as --key value (nested: --encoder.cnn_depth 48).",
    )
    parser.add_argument("--replay", type=pathlib.Path, required=True, help="a directory of episode .npz files")
    parser.add_argument("--out", type=pathlib.Path, required=True, help="JSON lines, one per evaluation")
    parser.add_argument("--updates", type=int, default=2000)
    parser.add_argument("--eval-updates", type=int, default=500, help="updates between evaluations")
    parser.add_argument("--holdout", type=int, default=10, help="newest episodes kept out of training")
    parser.add_argument("--windows", type=int, default=16, help="open-loop windows (as diagnose.py)")
    parser.add_argument("--length", type=int, default=64, help="open-loop window length (as diagnose.py)")
    parser.add_argument("--context", type=int, default=5, help="observed steps per window (as diagnose.py)")
    parser.add_argument("--configs", nargs="*", default=[], help="named blocks of configs.yaml, merged in order")
    args, rest = parser.parse_known_args(argv)
    if args.updates < 1 or args.eval_updates < 1 or args.windows < 1:
        raise tools.ConfigError(
            f"--updates ({args.updates}), --eval-updates ({args.eval_updates}) and --windows "
            f"({args.windows}) must be positive"
        )
    if not 0 < args.context < args.length:
        raise tools.ConfigError(f"--context ({args.context}) must lie in 1..{args.length - 1} (below --length)")
    if not args.replay.is_dir():
        raise tools.ConfigError(f"--replay {args.replay} is not a directory (a run's train_eps)")
    return args, tools.load_config(args.configs, rest)


def split_episodes(episodes: list[dict], holdout: int, length: int, batch_length: int) -> tuple[list, list]:
    """Episodes oldest first -> (training episodes, the newest ``holdout``), with a clear error when
    there are too few, or none long enough for a window."""
    if not 0 < holdout < len(episodes):
        raise tools.ConfigError(
            f"--holdout {holdout} needs 1..{len(episodes) - 1} of the {len(episodes)} episodes "
            f"on disk; use a smaller --holdout or a replay with more episodes"
        )
    train, held = episodes[:-holdout], episodes[-holdout:]
    if not any(len(e["reward"]) >= length for e in held):
        raise tools.ConfigError(f"no held-out episode holds {length} steps; use a smaller --length")
    if sum(len(e["reward"]) for e in train) < batch_length:
        raise tools.ConfigError(f"the training episodes hold fewer than batch_length ({batch_length}) steps")
    return train, held


def fill_replay(episodes: list[dict]) -> replay_lib.Replay:
    """A replay holding exactly ``episodes``, whole (one spare slot per episode: a ring buffer that
    is exactly full would be as well, the spare slots only keep it from ever wrapping)."""
    replay = replay_lib.Replay(sum(len(e["reward"]) for e in episodes) + len(episodes))
    for episode in episodes:
        replay.add_episode(episode)
    return replay


def check_keys(episodes: list[dict], observation_space, configs: list[str]) -> None:
    """The config's env observes keys the episodes lack (a replay of another suite or config) -> a clear error."""
    missing = sorted(set(observation_space.spaces) - set(episodes[0]))
    if missing:
        raise tools.ConfigError(
            f"the episodes hold no {', '.join(missing)}, which --configs {' '.join(configs)} "
            f"observes; pass the configs the run was trained with (its config.yaml)"
        )


def evaluation_row(errors: dict) -> dict[str, float]:
    """diagnose.open_loop_error's per-step curves -> the row's scalars."""
    row = {"heldout_kl": errors["kl"]}
    for key, curves in errors.items():
        if isinstance(curves, dict):
            row[f"{key}_model"] = float(np.mean(curves["model"]))
            row[f"{key}_repeat_last"] = float(np.mean(curves["repeat_last"]))
            row[f"{key}_model_step1"] = curves["model"][0]
            row[f"{key}_repeat_last_step1"] = curves["repeat_last"][0]
            row[f"{key}_reconstruction"] = curves["reconstruction"]
    return row


def evaluate(agent, windows: dict, context: int, seed: int) -> dict[str, float]:
    """The held-out open-loop row, with torch's generator forked and seeded: the same latent samples
    at every evaluation, and the training's generator untouched."""
    with torch.random.fork_rng(devices=[agent.device] if agent.device.type == "cuda" else []):
        torch.manual_seed(seed)
        agent.eval()
        try:
            return evaluation_row(open_loop_error(agent, windows, context))
        finally:
            agent.train()


def train(args, config) -> list[dict]:
    import envs

    tools.set_deterministic(config.deterministic_run)
    tools.set_seed(config.seed)
    env = envs.make_env(config.task, dreamer.env_config(config, dreamer.Schedule.from_config(config)), seed=config.seed)
    agent = dreamer.Dreamer(env.observation_space, env.action_space, config, tools.resolve_device(config.device))
    episodes = dreamer.drop_stale_keys(replay_lib.load_episodes(args.replay), env.observation_space)
    env.close()
    if not episodes:
        raise tools.ConfigError(f"{args.replay} holds no episodes (.npz files of a run's train_eps)")
    check_keys(episodes, env.observation_space, args.configs)
    train_eps, held = split_episodes(episodes, args.holdout, args.length, config.batch_length)
    replay = fill_replay(train_eps)
    windows = replay_lib.sample_windows(held, args.windows, args.length, np.random.default_rng(config.seed + 1))
    del episodes, train_eps, held  # the replay holds its own copy of the frames
    losses = (
        TRAINING_METRICS
        + tuple(f"{key}_loss" for key in agent.world_model.heads["decoder"].cnn_shapes)
        + tuple(f"{key}_loss" for key in agent.world_model.heads["decoder"].mlp_shapes)
    )
    sample_rng = np.random.default_rng(config.seed)
    accumulator, rows, seconds = tools.MetricAccumulator(), [], 0.0
    nonfinite = torch.zeros((), dtype=torch.int64, device=agent.device)  # read (a host sync) per evaluation only
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as out:
        for update in range(args.updates + 1):  # update 0: the untrained model, for scale
            if update:
                start = time.perf_counter()
                metrics = agent.update_world_model(replay.sample(config.batch_size, config.batch_length, sample_rng))[2]
                accumulator.add({k: v for k, v in metrics.items() if k in losses})
                nonfinite += (~torch.isfinite(metrics["model_grad_norm"])).long()  # clip_and_step skipped those
                seconds += time.perf_counter() - start
            if update % args.eval_updates and update != args.updates:
                continue
            row = {
                "update": update,
                "seconds": seconds,
                "nonfinite_updates": int(nonfinite),
                **accumulator.means(),
                **evaluate(agent, windows, args.context, config.seed + 2),
            }
            rows.append(row)
            out.write(json.dumps(row) + "\n")
            out.flush()
            print(
                f"update {update}: " + ", ".join(f"{k} {v:.4g}" for k, v in row.items() if k != "update"),
                file=sys.stderr,
            )
    return rows


def table(rows: list[dict], keys: list[str]) -> str:
    columns = ["update", "seconds", "model_loss"] + [
        f"{k}_{s}" for k in keys for s in ("model_step1", "repeat_last_step1", "model", "repeat_last", "reconstruction")
    ]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        lines.append(
            "| "
            + " | ".join(str(row[c]) if c == "update" else f"{row[c]:.4g}" if c in row else "n/a" for c in columns)
            + " |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    import envs
    from envs import gl

    torch.set_flush_denormal(True)
    try:
        args, config = parse_args(sys.argv[1:] if argv is None else argv)
        rows = train(args, config)
    except (tools.ConfigError, envs.UnknownTaskError, gl.HeadlessGLError, ImportError) as error:
        print(f"error: {error}", file=sys.stderr)  # problems the user fixes: one line, as dreamer.py
        return 2
    keys = sorted({k[: -len("_model")] for k in rows[-1] if k.endswith("_model")})
    print(table(rows, keys))
    return 0


if __name__ == "__main__":
    sys.exit(main())
