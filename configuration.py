"""Config loading and validation: configs.yaml's blocks merged with the command line into a
read-only :class:`Config` (:func:`load_config`), every key's type and range checked (:data:`RANGES`),
``time_budget``'s durations (:func:`parse_duration`), and the resolved config saved to a run's logdir
(:func:`save_config`).

Also the two errors a run reports in one line: :class:`ConfigError` (a problem the user fixes) and
:class:`RunError` (a fault that stops a run). ``dreamer.main`` catches them side by side, and every
module that raises one already imports this one.
"""

from __future__ import annotations

import difflib
import io
import json
import math
import pathlib
import re
from typing import Any, Iterable, Mapping

from ruamel.yaml import YAML

import storage  # save_config writes atomically; storage imports this module back for ConfigError

CONFIG_PATH = pathlib.Path(__file__).resolve().parent / "configs.yaml"

# Keys whose default is null: the type a value must have when one is given.
NULLABLE_TYPES: dict[str, type] = {"logdir": str, "camera": int}


# --------------------------------------------------------------------------- errors


class ConfigError(ValueError):
    """A config problem the user can fix: unknown key, wrong type, unknown block."""


class RunError(RuntimeError):
    """A fault that stops a run, said in one line (a full disk, an env that fails every reset,
    repeated non-finite updates); the checkpoint on disk is the last good one."""


# --------------------------------------------------------------------------- config


class Config(Mapping):
    """Read-only nested mapping with attribute access (``config.actor.lr``)."""

    def __init__(self, data: Mapping[str, Any]):
        object.__setattr__(self, "_data", {k: Config(v) if isinstance(v, Mapping) else v for k, v in data.items()})

    def __getattr__(self, name: str) -> Any:
        try:
            return self._data[name]
        except KeyError:
            raise AttributeError(f"config has no key '{name}'") from None

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("Config is read-only; set keys in configs.yaml or on the command line")

    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self):
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def to_dict(self) -> dict[str, Any]:
        return {k: v.to_dict() if isinstance(v, Config) else v for k, v in self._data.items()}

    def __repr__(self) -> str:
        return f"Config({self.to_dict()})"


def _yaml() -> YAML:
    yaml = YAML(typ="safe", pure=True)
    yaml.default_flow_style = False
    return yaml


def read_blocks(path: pathlib.Path = CONFIG_PATH) -> dict[str, dict[str, Any]]:
    with open(path) as f:
        return _yaml().load(f)


def _flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _closest(name: str, valid: Iterable[str]) -> str:
    valid = list(valid)
    close = difflib.get_close_matches(name, valid, n=3, cutoff=0.5)
    if not close:  # a nested key typed with a wrong parent: match on the last part
        leaf = name.rsplit(".", 1)[-1]
        close = [v for v in valid if v.rsplit(".", 1)[-1] == leaf][:3]
    return ", ".join(close) if close else "(none close; see configs.yaml)"


# Keys whose value is a word or a number (their ranges, in RANGES, say which).
WORD_OR_INT_KEYS = ("plan_precision", "cpu_precision")


def _check_type(key: str, value: Any, default: Any) -> Any:
    """Coerce ``value`` to the type of ``default`` or raise a ConfigError naming both."""
    if key in WORD_OR_INT_KEYS and isinstance(value, (str, int, float)) and not isinstance(value, bool):
        return int(value) if isinstance(value, float) and value.is_integer() else value
    if default is None:
        expected = NULLABLE_TYPES.get(key.rsplit(".", 1)[-1])
        if value is None or expected is None:
            return value
        default = expected()
    expected_type = type(default)
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif isinstance(default, str):
        if isinstance(value, str):
            return value
    elif isinstance(default, list):
        if isinstance(value, list):
            return value
        if isinstance(value, tuple):
            return list(value)
    elif isinstance(default, dict):
        if isinstance(value, dict):
            return value
    raise ConfigError(f"config key '{key}' got {value!r} ({type(value).__name__}); expected {expected_type.__name__}")


def _parse_value(text: str) -> Any:
    """A command-line value as YAML would read it: ``3e-5`` -> float, ``True`` -> bool, ``[64, 64]``."""
    try:
        value = _yaml().load(io.StringIO(text))
    except Exception:
        return text
    return text if value is None and text not in ("null", "None", "~") else value


def _set_nested(data: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, leaf = dotted.split(".")
    for part in parents:
        data = data[part]
    data[leaf] = value


def _merge(base: dict[str, Any], override: Mapping[str, Any], valid: dict[str, Any], where: str, prefix=""):
    for key, value in override.items():
        name = f"{prefix}{key}"
        if name not in valid and not any(v.startswith(name + ".") for v in valid):
            raise ConfigError(f"unknown config key '{name}' in {where}; closest valid names: {_closest(name, valid)}")
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            _merge(base[key], value, valid, where, name + ".")
        else:
            base[key] = _check_type(name, value, valid.get(name, base.get(key)))


def load_config(names: Iterable[str] = (), overrides: Iterable[str] = (), path=CONFIG_PATH) -> Config:
    """Merge ``defaults``, then each named block in order, then ``--key value`` overrides.

    ``overrides`` is the remaining argv, e.g. ``["--actor.lr", "3e-5", "--steps", "2000"]``.
    Raises :class:`ConfigError` with one clear line on an unknown key, block or a wrong type.
    """
    blocks = read_blocks(path)
    config = json.loads(json.dumps(blocks["defaults"]))  # deep copy of plain data
    valid = _flatten(config)
    for name in names:
        if name not in blocks or name == "defaults":
            choices = [b for b in blocks if b != "defaults"]
            raise ConfigError(f"unknown config block '{name}'; closest: {_closest(name, choices)}")
        _merge(config, blocks[name], valid, f"block '{name}'")
    overrides = list(overrides)
    i = 0
    while i < len(overrides):
        flag = overrides[i]
        if not flag.startswith("--") or len(flag) < 3:
            raise ConfigError(f"expected '--key value' on the command line, got '{flag}'")
        key = flag[2:]
        if i + 1 >= len(overrides):
            raise ConfigError(f"config key '{key}' on the command line has no value")
        value = _parse_value(overrides[i + 1])
        if key not in valid:
            if isinstance(config.get(key), dict) and isinstance(value, dict):
                _merge(config[key], value, valid, "the command line", key + ".")
                i += 2
                continue
            raise ConfigError(
                f"unknown config key '{key}' on the command line; closest valid names: {_closest(key, valid)}"
            )
        _set_nested(config, key, _check_type(key, value, valid[key]))
        i += 2
    check_ranges(config)
    return Config(config)


# --------------------------------------------------------------------------- value ranges


def _is_regex(value: Any) -> bool:
    try:
        re.compile(value)
    except (re.error, TypeError):
        return False
    return True


def _is_duration(value: Any) -> bool:
    try:
        parse_duration(value)
    except ValueError:
        return False
    return True


def _logdir_ok(value: Any) -> bool:
    return value is None or not pathlib.Path(value).expanduser().exists() or pathlib.Path(value).expanduser().is_dir()


DURATION_FORMS = "a duration such as 24h, 90m, 3600s, 1h30m, 1.5d or a number of seconds; null or 0 for none"
_ABOVE_0 = (lambda v: v > 0, "a number > 0")
_COUNT = (lambda v: v >= 1, "an integer >= 1")
_COUNT_0 = (lambda v: v >= 0, "an integer >= 0")
_RATE = (lambda v: 0.0 <= v <= 1.0, "a number in [0, 1]")
_REGEX = (_is_regex, "a regular expression that compiles (e.g. image|map, '.*', '$^' for none)")


def _one_of(*choices: str):
    return (lambda v: v in choices, f"one of {', '.join(choices)}")


_PRECISION = (lambda v: v in (16, 32), "16 (bfloat16 autocast) or 32 (fp32)")


# The allowed range of every key that has one (types are checked at merge, against `defaults`).
# Checked after defaults, blocks and the command line are merged; a failure is one line naming
# the key, the value and what is allowed. Components check only what spans keys (e.g. Plan2Explore's
# disag_offset < batch_length).
RANGES: dict[str, tuple[Any, str]] = {
    # run and schedule [frames or steps]
    "steps": _ABOVE_0,
    "eval_every": _ABOVE_0,
    "log_every": _ABOVE_0,
    "checkpoint_every": _ABOVE_0,
    "video_every": (lambda v: v >= 0, "a number >= 0 (0 = off)"),
    "video_batch": _COUNT,
    "eval_episode_num": _COUNT,
    "expl_until": (lambda v: v >= 0, "a number >= 0 (0 = always)"),
    "time_budget": (_is_duration, DURATION_FORMS),
    "precision": _PRECISION,
    "cpu_precision": (
        lambda v: v in ("auto", 16, 32),
        "auto (bf16 where the CPU has it natively and a timed update is faster), 16 (bfloat16 autocast) or 32 (fp32)",
    ),
    "logdir": (_logdir_ok, "a directory, or a path that does not exist yet (a run's own logdir resumes)"),
    # environment
    "action_repeat": _COUNT,
    "time_limit": _ABOVE_0,
    "prefill": _COUNT_0,
    "size": (
        lambda v: len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in v),
        "two positive integers [height, width]",
    ),
    # world model
    "dyn_hidden": _COUNT,
    "dyn_deter": _COUNT,
    "dyn_stoch": _COUNT,
    "dyn_discrete": _COUNT_0,
    "dyn_rec_depth": _COUNT,
    "units": _COUNT,
    "unimix_ratio": _RATE,
    "kl_free": (lambda v: v >= 0, "a number >= 0"),
    "dyn_scale": (lambda v: v >= 0, "a number >= 0"),
    "rep_scale": (lambda v: v >= 0, "a number >= 0"),
    "encoder.cnn_keys": _REGEX,
    "encoder.mlp_keys": _REGEX,
    "decoder.cnn_keys": _REGEX,
    "decoder.mlp_keys": _REGEX,
    "encoder.cnn_depth": _COUNT,
    "decoder.cnn_depth": _COUNT,
    "encoder.minres": _COUNT,
    "decoder.minres": _COUNT,
    "encoder.mlp_layers": _COUNT_0,
    "decoder.mlp_layers": _COUNT_0,
    "encoder.mlp_units": _COUNT,
    "decoder.mlp_units": _COUNT,
    "initial": _one_of("learned", "zeros"),
    # training
    "batch_size": _COUNT,
    "batch_length": (lambda v: v >= 2, "an integer >= 2"),
    "train_ratio": _ABOVE_0,
    "pretrain": _COUNT_0,
    "max_nonfinite_updates": _COUNT,
    "model_lr": _ABOVE_0,
    "dataset_size": _COUNT,
    "grad_clip": _ABOVE_0,
    # actor-critic
    "discount": _RATE,
    "discount_lambda": _RATE,
    "imag_horizon": (lambda v: v >= 2, "an integer >= 2"),
    "imag_gradient": _one_of("dynamics", "reinforce", "both"),
    "imag_gradient_mix": _RATE,
    "actor.unimix_ratio": _RATE,
    "critic.lr": _ABOVE_0,
    # 0 freezes the actor at its initial weights (Adam moves nothing): the learning test's control
    "actor.lr": (lambda v: v >= 0, "a number >= 0 (0 = the actor never learns)"),
    "actor.dist": _one_of("normal", "onehot"),
    "critic.slow_target_fraction": _RATE,
    "critic.slow_target_update": _COUNT,
    # exploration
    "expl_behavior": _one_of("greedy", "random", "plan2explore"),
    "disag_target": _one_of("stoch", "deter", "embed", "feat"),
    "disag_models": (lambda v: v >= 2, "an integer >= 2"),
    "disag_offset": _COUNT_0,
    "disag_layers": _COUNT_0,
    "disag_units": _COUNT,
    # planner
    "plan_max_horizon": _COUNT,
    "plan_choices": _COUNT,
    "plan_entropy_source": _one_of("prior", "head", "disagreement"),
    "plan_novelty_weight": (lambda v: v >= 0, "a number >= 0 (0 = no novelty term)"),
    "plan_precision": (
        lambda v: v in ("auto", 16, 32),
        "auto (bf16 where native and faster), 16 (bfloat16 autocast) or 32 (fp32)",
    ),
    "meta_action_quant": (lambda v: v >= 2, "an integer >= 2"),
    "seq_length": _COUNT,
    "num_cells": _COUNT,
    "lr": _ABOVE_0,
    "buffer_size": _COUNT,
    "buffer_minimum": _COUNT_0,
    "plan_train_every": _COUNT,
    "plan_update_size": _COUNT_0,
    "num_epochs": _COUNT,
    "sub_batch_size": _COUNT,
    "clip_epsilon": _ABOVE_0,
    "gamma": _RATE,
    "lmbda": _RATE,
    "entropy_eps": (lambda v: v >= 0, "a number >= 0"),
    # the model-free PPO baseline (scripts/ppo.py)
    "ppo.rollout_length": _COUNT,
    "ppo.epochs": _COUNT,
    "ppo.minibatch_size": _COUNT,
    "ppo.value_loss": _one_of("mse", "smooth_l1"),
    "ppo.gamma": _RATE,
    "ppo.lmbda": _RATE,
    "ppo.mlp_layers": _COUNT,
    "ppo.mlp_units": _COUNT,
    "ppo.cnn_depth": _COUNT,
    "ppo.cnn_units": _COUNT,
}


def check_ranges(config: Mapping[str, Any]) -> None:
    """Raise :class:`ConfigError` for the first key of :data:`RANGES` whose value is out of range."""
    flat = _flatten(config)
    for key, (allowed, description) in RANGES.items():
        if key in flat and not (flat[key] is None and key in ("logdir", "time_budget")) and not allowed(flat[key]):
            raise ConfigError(f"config key '{key}' got {flat[key]!r}; allowed: {description}")


_DURATION_UNITS = {"s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0}
_NUMBER = r"(?:\d+(?:\.\d*)?|\.\d+)"


def parse_duration(value: Any) -> float | None:
    """A wall-clock budget -> seconds, or None for no budget.

    ``"24h"`` -> 86400.0, ``"90m"`` -> 5400.0, ``"1h30m"`` -> 5400.0, ``"3600s"``, ``"3600"`` and
    ``3600`` -> 3600.0; ``None``, ``0``, ``"0"``, ``"null"``, ``"none"`` and ``""`` -> None.
    Anything else (a negative number, an unknown unit, a bool) raises ValueError naming the forms.
    """
    bad = ValueError(f"expected {DURATION_FORMS}")
    if value is None:
        return None
    if isinstance(value, bool):
        raise bad
    if isinstance(value, (int, float)):
        seconds = float(value)
    elif isinstance(value, str):
        text = re.sub(r"\s+", "", value).lower()
        if text in ("", "null", "none", "~"):
            return None
        if re.fullmatch(_NUMBER, text):
            seconds = float(text)
        elif re.fullmatch(rf"(?:{_NUMBER}[smhd])+", text):
            seconds = sum(float(n) * _DURATION_UNITS[u] for n, u in re.findall(rf"({_NUMBER})([smhd])", text))
        else:
            raise bad
    else:
        raise bad
    if not math.isfinite(seconds) or seconds < 0:
        raise bad
    return seconds or None


def save_config(config: Config, path: pathlib.Path) -> None:
    buffer = io.StringIO()
    _yaml().dump(config.to_dict(), buffer)
    storage.atomic_write_bytes(path, buffer.getvalue().encode())
