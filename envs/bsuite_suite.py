"""bsuite (Osband et al., "Behaviour Suite for Reinforcement Learning", ICLR 2020) through dm_env.

Tasks: ``bsuite_<experiment>/<index>`` as bsuite names its ids (``bsuite_deep_sea/4``: Deep Sea of
size 18), and ``bsuite_deep_sea_<size>`` for a Deep Sea size directly (bsuite's action mapping seed,
42, as in its sweep). Observations: ``vector``, the environment's observation flattened to float32
(Deep Sea: the one-hot of the agent's cell, N x N). Actions: ``Discrete`` (the factory's
``OneHotAction`` makes them one-hot). An episode's end with discount 0 is a termination, one with
discount 1 a truncation (Deep Sea's always terminate, after exactly N steps).

With ``csv_dir``, every episode also goes through bsuite's own ``Logging`` wrapper and CSV logger
(``bsuite/logging/csv_logging.py``), so that bsuite's analysis code (``csv_load.load_bsuite``,
``experiments/deep_sea/analysis.py``) reads a run of this library as any agent's. A direct size
that is in bsuite's sweep logs under that sweep id; one that is not (``deep_sea_6``) under
``deep_sea/size6``, which bsuite's sweep does not score. The logger's rows and counters are in
:meth:`state_dict`, so a resumed run appends to the same CSV instead of starting it over.
"""

from __future__ import annotations

import difflib
from typing import Any, Mapping

import gymnasium as gym
import numpy as np
from gymnasium import spaces

DEEP_SEA_MAPPING_SEED = 42  # bsuite's deep_sea sweep uses this mapping seed for every size


def _sweep():
    try:
        from bsuite import sweep
    except ImportError as error:  # pragma: no cover - the suite's dependency is missing
        raise ImportError(
            "the bsuite suite needs the bsuite package: pip install -e '.[bsuite]' (or pip install bsuite)"
        ) from error
    return sweep


def resolve(name: str) -> tuple[str, dict[str, Any], str]:
    """``'deep_sea/4'`` or ``'deep_sea_10'`` -> ``(experiment, constructor kwargs, bsuite id for logging)``;
    an unknown name is one line naming what exists."""
    from envs import UnknownTaskError

    sweep = _sweep()
    experiments = sorted({bsuite_id.split(sweep.SEPARATOR)[0] for bsuite_id in sweep.SWEEP})
    if sweep.SEPARATOR in name:
        experiment = name.split(sweep.SEPARATOR)[0]
        if name in sweep.SETTINGS:
            return experiment, dict(sweep.SETTINGS[name]), name
        if experiment in experiments:
            ids = [i for i in sweep.SWEEP if i.startswith(experiment + sweep.SEPARATOR)]
            raise UnknownTaskError(f"unknown bsuite id '{name}': {experiment} has ids {ids[0]} .. {ids[-1]}")
    else:
        experiment, _, size = name.rpartition("_")
        if experiment == "deep_sea":
            if not size.isdigit() or int(size) < 1:
                raise UnknownTaskError(f"bsuite_deep_sea_<size> needs a positive integer size, got '{size}'")
            kwargs = {"size": int(size), "mapping_seed": DEEP_SEA_MAPPING_SEED}
            same = [i for i, s in sweep.SETTINGS.items() if i.startswith("deep_sea/") and s == kwargs]
            return "deep_sea", kwargs, same[0] if same else f"deep_sea{sweep.SEPARATOR}size{size}"
        experiment = name
    close = difflib.get_close_matches(experiment, experiments, n=3)
    raise UnknownTaskError(
        f"unknown bsuite task '{name}': use bsuite_<experiment>/<index> with experiment one of "
        f"{', '.join(experiments)} (e.g. bsuite_deep_sea/0), or bsuite_deep_sea_<size>"
        + (f"; closest: {', '.join(close)}" if close else "")
    )


class BSuite(gym.Env):
    """One bsuite environment as a gymnasium env (see the module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, name: str, seed: int | None = None, csv_dir: str | None = None):
        from bsuite import bsuite as bsuite_lib

        experiment, kwargs, self.bsuite_id = resolve(name)
        if "seed" in bsuite_lib.EXPERIMENT_NAME_TO_ENVIRONMENT[experiment].__init__.__code__.co_varnames:
            kwargs.setdefault("seed", seed)
        self._raw = bsuite_lib.load(experiment, kwargs)
        self._env = self._raw
        self._logger = None
        if csv_dir is not None:
            from bsuite.logging import csv_logging
            from bsuite.utils import wrappers

            # overwrite: a resumed run rewrites the file from the rows its checkpoint restored
            self._logger = csv_logging.Logger(self.bsuite_id, str(csv_dir), overwrite=True)
            self._env = wrappers.Logging(self._raw, self._logger)
        obs_spec, action_spec = self._raw.observation_spec(), self._raw.action_spec()
        self.observation_space = spaces.Dict(
            {"vector": spaces.Box(-np.inf, np.inf, (int(np.prod(obs_spec.shape)),), dtype=np.float32)}
        )
        self.action_space = spaces.Discrete(int(action_spec.num_values))

    @property
    def raw(self):
        """bsuite's own environment (Deep Sea: its ``_action_mapping``, ``_row``, ``_column``)."""
        return self._raw

    def _obs(self, timestep) -> dict[str, np.ndarray]:
        return {"vector": np.asarray(timestep.observation, np.float32).reshape(-1)}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs(self._env.reset()), {}

    def step(self, action):
        timestep = self._env.step(int(np.asarray(action).reshape(-1)[0]) if np.ndim(action) else int(action))
        last = timestep.last()
        terminated = bool(last and timestep.discount == 0.0)
        info = {}
        if last and hasattr(self._raw, "bsuite_info"):
            info["episode_log"] = {f"bsuite_{k}": float(v) for k, v in self._raw.bsuite_info().items()}
        return self._obs(timestep), float(timestep.reward or 0.0), terminated, bool(last and not terminated), info

    # ------------------------------------------------------------------ resume

    _RAW_COUNTERS = ("_total_bad_episodes", "_denoised_return")
    _LOG_COUNTERS = ("_steps", "_episode", "_total_return")

    def state_dict(self) -> dict[str, Any]:
        """bsuite's scoring counters and, with CSV logging, the logger's rows and counters."""
        state = {"raw": {k: getattr(self._raw, k) for k in self._RAW_COUNTERS if hasattr(self._raw, k)}}
        if self._logger is not None:
            state["log"] = {k: getattr(self._env, k) for k in self._LOG_COUNTERS}
            state["rows"] = [dict(row) for row in self._logger._data]
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        for key, value in state.get("raw", {}).items():
            setattr(self._raw, key, value)
        if self._logger is not None and "log" in state:
            for key, value in state["log"].items():
                setattr(self._env, key, value)
            self._logger._data = [dict(row) for row in state.get("rows", [])]
            if self._logger._data:  # the CSV as of the checkpoint (rows a killed run wrote after it go)
                import pandas as pd

                pd.DataFrame(self._logger._data).to_csv(self._logger._save_path, index=False)
