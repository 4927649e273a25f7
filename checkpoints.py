"""Checkpoints: what a run saves to resume exactly, written atomically beside the previous one.

:func:`write_checkpoint` (models, optimisers, counters, every RNG, the env's own state; ``<name>.prev.pt``
keeps the one it replaces), :func:`read_checkpoint` (the newest readable of the two),
:func:`load_checkpoint` (restore in place, or one line naming the config keys that changed), and
:func:`trim_metrics` (the metric lines a crash logged past the checkpoint).
"""

from __future__ import annotations

import json
import pathlib
import sys
from typing import Any, Mapping

import numpy as np
import torch

import configuration
import machine
import storage

CHECKPOINT = "checkpoint.pt"


def previous_checkpoint(path: pathlib.Path) -> pathlib.Path:
    return path.with_name(path.stem + ".prev" + path.suffix)


def write_checkpoint(
    path: pathlib.Path, agent, counters: Mapping[str, Any], sample_rng: np.random.Generator, env=None
) -> bool:
    """Models, optimisers, counters, every RNG and the env's own state, written atomically; the
    one it replaces becomes ``<name>.prev.pt``. A model with a non-finite parameter is never
    written (the files on disk stay the last finite ones) -> False."""
    if not bool(torch.stack([torch.isfinite(p).all() for p in agent.parameters()]).all()):  # one sync
        print(
            f"warning: not writing {path}: the model has non-finite parameters; the checkpoints on disk are "
            f"the last finite ones",
            file=sys.stderr,
        )
        return False
    env = getattr(env, "unwrapped", env)
    env_state = env.state_dict() if hasattr(env, "state_dict") else None
    storage.atomic_torch_save(
        {
            "agent": agent.state_dict(),
            "optimizers": agent.optimizer_state(),
            "planner": agent.planner_state(),
            "counters": dict(counters),
            "rng": machine.rng_state(),
            "sample_rng": sample_rng.bit_generator.state,
            "env": env_state,
        },
        path,
        keep_previous=previous_checkpoint(path),
    )
    return True


def read_checkpoint(path: pathlib.Path, device) -> tuple[pathlib.Path, dict[str, Any]] | None:
    """The newest readable of ``path`` and its ``.prev`` copy -> ``(path used, contents)``, or None
    when neither exists; an unreadable one is passed over with a one-line warning."""
    errors = []
    for candidate in (path, previous_checkpoint(path)):
        if not candidate.exists():
            continue
        try:
            return candidate, torch.load(candidate, map_location=device, weights_only=False)
        except Exception as error:
            errors.append(f"{candidate.name}: {type(error).__name__}: {error}")
            print(
                f"warning: cannot read {candidate} ({type(error).__name__}); trying the previous checkpoint",
                file=sys.stderr,
            )
    if errors:
        raise configuration.ConfigError(
            f"no readable checkpoint in {path.parent} ({'; '.join(errors)}); move them away "
            f"to start the run over from its episodes"
        )
    return None


def config_differences(previous: Mapping[str, Any] | None, config) -> list[str]:
    """``key: old -> new`` for every key whose value differs between two configs (run keys aside)."""
    if not previous:
        return []
    flatten = lambda d, pre="": {
        k2: v2
        for k, v in d.items()
        for k2, v2 in (flatten(v, f"{pre}{k}.").items() if isinstance(v, Mapping) else [(f"{pre}{k}", v)])
    }
    old, new = flatten(previous), flatten(config.to_dict())
    ignored = {
        "logdir",
        "steps",
        "time_budget",
        "device",
        "eval_every",
        "log_every",
        "checkpoint_every",
        "video_every",
        "video_batch",
        "memory_warn_factor",
    }
    return [
        f"{k}: {old.get(k)!r} -> {new.get(k)!r}"
        for k in sorted(set(old) | set(new))
        if k not in ignored and old.get(k) != new.get(k)
    ]


def load_checkpoint(
    path: pathlib.Path,
    agent,
    counters: dict[str, Any],
    sample_rng: np.random.Generator,
    env=None,
    previous_config: Mapping[str, Any] | None = None,
    config=None,
) -> pathlib.Path | None:
    """Restore what :func:`write_checkpoint` wrote, in place (from ``.prev`` when the newest cannot
    be read) -> the file used, or None when there is none. ``previous_config`` (the logdir's
    config.yaml before this start) names the keys that differ when the checkpoint does not fit."""
    found = read_checkpoint(path, agent.device)
    if found is None:
        return None
    used, checkpoint = found
    try:
        agent.load_state_dict(checkpoint["agent"])
        agent.load_optimizer_state(checkpoint["optimizers"])
        agent.load_planner_state(checkpoint.get("planner"))
    except Exception as error:
        differ = config_differences(previous_config, config) if config is not None else []
        hint = (
            f"keys that differ from the run's config.yaml: {', '.join(differ[:8])}"
            if differ
            else "a changed model, planner or expl_behavior key?"
        )
        raise configuration.ConfigError(
            f"cannot resume from {used}: {type(error).__name__}: {error}. The checkpoint does "
            f"not fit this config ({hint}); use a new --logdir or the run's config.yaml "
            f"settings"
        ) from error
    counters.update(checkpoint["counters"])
    machine.set_rng_state(checkpoint["rng"])
    sample_rng.bit_generator.state = checkpoint["sample_rng"]
    env = getattr(env, "unwrapped", env)
    if checkpoint.get("env") is not None and hasattr(env, "load_state_dict"):
        env.load_state_dict(checkpoint["env"])
    return used


def trim_metrics(path: pathlib.Path, last_step: int) -> None:
    """After a crash, drop metric lines logged past the checkpoint the run resumes from."""
    if not path.exists():
        return
    kept = [line for line in path.read_text().splitlines() if line and json.loads(line)["step"] <= last_step]
    storage.atomic_write_bytes(path, ("\n".join(kept) + "\n" if kept else "").encode())
