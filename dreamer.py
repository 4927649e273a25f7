"""The command line, and a finished run for analysis.

    python dreamer.py --configs dmc_vision --task dmc_walker_walk --logdir runs/walker

``--configs`` names blocks of configs.yaml, merged in order; any key can follow as ``--key value``.
Rerunning on the same logdir resumes. The loop itself is :mod:`loop` (:class:`loop.TrainingLoop`, phase
by phase), the agent :mod:`agent`, checkpoints :mod:`checkpoints`; their names are re-exported here
(``dreamer.train``, ``dreamer.Dreamer``, ``dreamer.load_run``, ...) as scripts and tests use them.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
from typing import Any, Mapping

import torch

import configuration
import machine
import replay as replay_lib
import storage
from agent import Dreamer, check_observation_keys, fit_to_env, maybe_compile
from checkpoints import (
    CHECKPOINT,
    config_differences,
    load_checkpoint,
    previous_checkpoint,
    read_checkpoint,
    trim_metrics,
    write_checkpoint,
)
from loop import (
    STEP_KEYS,
    Schedule,
    StopFlag,
    TrainingLoop,
    disk_full,
    drop_stale_keys,
    empty_step,
    env_config,
    mark_done_if_finished,
    run_episodes,
    stack_episode,
    train,
)

# what scripts and tests use as dreamer.<name>: the command line's own and the modules' re-exported
__all__ = [
    "Dreamer",
    "check_observation_keys",
    "fit_to_env",
    "maybe_compile",
    "CHECKPOINT",
    "config_differences",
    "load_checkpoint",
    "previous_checkpoint",
    "read_checkpoint",
    "trim_metrics",
    "write_checkpoint",
    "STEP_KEYS",
    "Schedule",
    "StopFlag",
    "TrainingLoop",
    "disk_full",
    "drop_stale_keys",
    "empty_step",
    "env_config",
    "mark_done_if_finished",
    "run_episodes",
    "stack_episode",
    "train",
    "load_run",
    "parse_args",
    "main",
]


def _merge_defaults(base: dict, override: Mapping[str, Any]) -> dict:
    out = dict(base)
    for key, value in override.items():
        nested = isinstance(value, Mapping) and isinstance(out.get(key), dict)
        out[key] = _merge_defaults(out[key], value) if nested else value
    return out


def load_run(
    logdir: pathlib.Path,
    device: str = "cpu",
    overrides: Mapping[str, Any] | None = None,
    need_episodes: bool = True,
    planner_state: bool = True,
):
    """A run directory, for analysis -> ``(config, agent with the checkpoint's weights in eval
    mode, episodes oldest first)``. Keys the run's config.yaml predates take today's defaults;
    ``overrides`` (top-level keys, e.g. ``{"eval_plan": True}``) replace the run's own; nothing is
    trained or written. ``need_episodes=False``: the episodes may be missing (an empty list).
    ``planner_state=False``: the checkpoint's meta-head is not loaded (for a planner of another kind
    than the run trained, e.g. ``plan_mpc``, which has none)."""
    logdir = pathlib.Path(logdir)
    for needed in ("config.yaml", CHECKPOINT):
        if not (logdir / needed).exists():
            raise configuration.ConfigError(f"{logdir} has no {needed}: is it a run directory (runs/.../<seed>)?")
    import envs  # as train() does: the env modules load on demand

    config = configuration.Config(
        {
            **_merge_defaults(
                configuration.load_config([], []).to_dict(), configuration.read_blocks(logdir / "config.yaml")
            ),
            **(overrides or {}),
        }
    )
    env = envs.make_env(config.task, env_config(config, Schedule.from_config(config)), seed=config.seed)
    agent = Dreamer(env.observation_space, env.action_space, config, torch.device(device))
    env.close()
    found = read_checkpoint(logdir / CHECKPOINT, agent.device)
    if found is None:
        raise configuration.ConfigError(f"{logdir} has no readable checkpoint")
    try:
        agent.load_state_dict(found[1]["agent"])
    except (KeyError, RuntimeError) as error:  # not this library's checkpoint, or another model's
        raise configuration.ConfigError(
            f"{found[0]} does not fit the run's config.yaml ({type(error).__name__}: {str(error).splitlines()[0]})"
        ) from None
    checkpoint = found[1]
    if planner_state:
        agent.load_planner_state(checkpoint.get("planner"))
    agent.eval()
    episodes = replay_lib.load_episodes(logdir / "train_eps") if need_episodes else []
    if need_episodes and not episodes:
        raise configuration.ConfigError(f"{logdir}/train_eps holds no episodes")
    return config, agent, episodes


def parse_args(argv: list[str], description: str = __doc__):
    parser = argparse.ArgumentParser(
        description=description,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Any config key can be set as --key value (nested: --actor.lr 3e-5).",
    )
    parser.add_argument("--configs", nargs="*", default=[], help="named blocks of configs.yaml, merged in order")
    args, rest = parser.parse_known_args(argv)
    return configuration.load_config(args.configs, rest)


def main(argv: list[str] | None = None, train_fn=None, description: str = __doc__) -> int:
    """Parse the command line and run ``train_fn`` (default :func:`train`); a problem the user
    fixes exits 2 with one line."""
    import envs
    from envs import gl

    machine.die_with_parent()
    try:
        config = parse_args(sys.argv[1:] if argv is None else argv, description)
        (train_fn or train)(config)
    except (configuration.ConfigError, envs.UnknownTaskError, gl.HeadlessGLError, ImportError) as error:
        # Problems the user fixes (a key, a task name, a missing package): one line, no traceback.
        print(f"error: {error}", file=sys.stderr)
        return 2
    except configuration.RunError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    except OSError as error:
        if not storage.is_disk_full(error):
            raise
        print(f"error: {disk_full(error)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
