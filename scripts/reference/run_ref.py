"""Train NM512/dreamerv3-torch, unmodified, on CPU: the reference side of results/parity/.

The reference code is not in this repository: it is imported from $DREAMERV3_TORCH when that is
set, else from third_party/dreamerv3-torch in the repository (git-ignored), where
``scripts/get_reference.sh`` puts NM512/dreamerv3-torch at 6ef8646 (results/parity/'s commit).
Its files are not changed; this harness only

* shims what current packages dropped: ``yaml.safe_load`` (removed in ruamel.yaml >= 0.18; the same
  safe loader) and the legacy ``gym`` package that envs/wrappers.py imports at module level (a stub
  whose ``Wrapper`` forwards attributes as gym's did);
* adds the ``gym_<id>`` tasks the reference lacks (:class:`GymnasiumAdapter`, through its own
  TimeLimit/SelectAction/UUID wrappers: what its ``make_env`` does for every suite);
* forces what a CPU run here needs: ``--device cpu`` (and ``cpu`` for the ``device="cuda"`` default
  arguments of ``networks.MLP`` and ``tools.DiscDist``, which some calls leave out), ``--compile False --parallel False --envs 1`` (its
  dmc_proprio block steps 4 envs per policy call; this library steps one), one thread per process
  (``--threads``), ``torch.set_flush_denormal(True)`` (as this library does on CPU), and
  ``MUJOCO_GL=egl`` instead of the osmesa its dreamer.py sets at import (the same frames, rendered
  on the GPU-less EGL of this machine; osmesa needs an extra package and is several times slower);
* skips the 64x64 render of every DMC step when no network reads ``image`` (its proprio runs:
  neither ``encoder.cnn_keys`` nor ``decoder.cnn_keys`` matches it), storing a black frame of the
  same shape instead: the same observations reach the networks, and the run's wall time measures
  the algorithm rather than the software renderer (12-44 ms a walker or reacher step here, against
  under 0.2 ms of physics: ``bench_ref_render.py``), as this library's proprio runs do not render
  either;
* adds ``elapsed_seconds`` (training wall time, summed over the run's starts, as this library's
  runs count theirs) to every line its logger writes: a start that resumes from the run's own
  ``latest.pt`` (the reference's resume, which it writes after each ``eval_every`` chunk) continues
  from the last value the logdir's ``metrics.jsonl`` holds, so the frames-to-seconds curve stays one
  run's (:func:`resumed_seconds`);
* hands freed heap memory back to the system at each of those lines (glibc's ``malloc_trim``): on
  CPU its updates free and reallocate growing buffers (``torch.cat`` in ``tools.static_scan``, new
  float batches in ``preprocess``) that glibc keeps in its heap, so its resident memory grew by about
  0.3 GB per 1,000 Pendulum frames (8.96 GB at 20k) with about 120 MB in use; one trim took a
  process from 1,677 MB to 420 MB. It changes no computation.

Usage (the reference's own command line, plus --threads):
  python scripts/reference/run_ref.py --configs dmc_proprio --task gym_Pendulum-v1 \\
      --logdir /tmp/ref --action_repeat 2 --time_limit 200 --steps 2e4 [--key value ...]
"""

from __future__ import annotations

import argparse
import functools
import os
import pathlib
import re
import sys
import time
import types
import warnings

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
DEFAULT_REFERENCE = ROOT / "third_party" / "dreamerv3-torch"  # where scripts/get_reference.sh puts it
# What every "not found" message says.
MISSING = "set DREAMERV3_TORCH to a copy of NM512/dreamerv3-torch or run scripts/get_reference.sh"


def reference_dir() -> pathlib.Path | None:
    """Where the reference's dreamer.py is, or None: $DREAMERV3_TORCH when set (the only place looked
    then), else third_party/dreamerv3-torch in the repository."""
    candidate = pathlib.Path(os.environ.get("DREAMERV3_TORCH") or DEFAULT_REFERENCE)
    return candidate if (candidate / "dreamer.py").exists() else None


# ---------------------------------------------------------------------------- shims
def install_shims() -> None:
    import gymnasium
    import ruamel.yaml as ruamel_yaml

    gym = types.ModuleType("gym")

    class Wrapper:  # legacy gym.Wrapper: unknown attributes come from the wrapped env
        def __init__(self, env):
            self.env = env

        def __getattr__(self, name):
            if name.startswith("__") or name == "env":
                raise AttributeError(name)
            return getattr(self.env, name)

    gym.Wrapper = Wrapper
    gym.Env = object
    gym.spaces = gymnasium.spaces
    sys.modules["gym"] = gym
    sys.modules["gym.spaces"] = gymnasium.spaces
    ruamel_yaml.safe_load = lambda text: ruamel_yaml.YAML(typ="safe", pure=True).load(text)


# ---------------------------------------------------------------------------- env adapter
class GymnasiumAdapter:
    """A gymnasium env (Box observations) in the reference's env API: ``reset() -> obs``,
    ``step(action) -> (obs, reward, done, info)``, obs a dict with ``vector``, a 1x1 ``image`` (its
    episode logger reads ``image`` of every episode; no network reads it), ``is_first``, ``is_last``,
    ``is_terminal``; ``info['discount']`` is 0 on a termination only, so a truncation (gymnasium's
    TimeLimit) bootstraps, as this library stores it. Actions in [-1, 1] are rescaled to the env's
    bounds (what its NormalizeActions does for DMC); ``action_repeat`` frames per step, rewards summed.
    """

    def __init__(self, env_id: str, action_repeat: int, seed: int):
        import gymnasium

        self._env = gymnasium.make(env_id, disable_env_checker=True)
        space = self._env.action_space
        self._low, self._high = space.low.astype(np.float64), space.high.astype(np.float64)
        self._repeat = int(action_repeat)
        self._seed = int(seed)
        self._episodes = 0
        dim = int(np.prod(self._env.observation_space.shape))
        self.observation_space = gymnasium.spaces.Dict(
            {
                "vector": gymnasium.spaces.Box(-np.inf, np.inf, (dim,), np.float32),
                "image": gymnasium.spaces.Box(0, 255, (1, 1, 3), np.uint8),
                "is_first": gymnasium.spaces.Box(0, 1, (), bool),
                "is_last": gymnasium.spaces.Box(0, 1, (), bool),
                "is_terminal": gymnasium.spaces.Box(0, 1, (), bool),
            }
        )
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, space.shape, np.float32)

    def _obs(self, vector, first=False, last=False, terminal=False):
        return {
            "vector": np.asarray(vector, np.float32).reshape(-1),
            "image": np.zeros((1, 1, 3), np.uint8),
            "is_first": first,
            "is_last": last,
            "is_terminal": terminal,
        }

    def reset(self):
        # The same per-episode seeds as this library's loop (seed + episode index).
        vector, _ = self._env.reset(seed=self._seed + self._episodes)
        self._episodes += 1
        return self._obs(vector, first=True)

    def step(self, action):
        action = np.asarray(action, np.float64)
        action = (action + 1.0) / 2.0 * (self._high - self._low) + self._low
        total = 0.0
        for _ in range(self._repeat):
            vector, reward, terminated, truncated, _ = self._env.step(action.astype(np.float32))
            total += float(reward)
            if terminated or truncated:
                break
        done = bool(terminated or truncated)
        info = {"discount": np.array(0.0 if terminated else 1.0, np.float32)}
        return self._obs(vector, last=done, terminal=bool(terminated)), total, done, info

    def close(self):
        self._env.close()


def images_read(config) -> bool:
    """Whether a network of the reference reads the ``image`` key (its encoder and decoder take the
    keys that ``re.match`` their ``cnn_keys``)."""
    return any(re.match(getattr(config, part)["cnn_keys"], "image") for part in ("encoder", "decoder"))


def skip_unread_renders(dmc) -> None:
    """Make the reference's ``DeepMindControl`` return a black frame of its image shape instead of
    rendering one (call it only where :func:`images_read` is false)."""

    def render(self, *args, **kwargs):
        return np.zeros(tuple(self._size) + (3,), np.uint8)

    dmc.DeepMindControl.render = render


def patch_make_env(dreamer, wrappers) -> None:
    original = dreamer.make_env

    def make_env(config, mode, id):
        if not config.task.startswith("gym_"):
            return original(config, mode, id)
        env = GymnasiumAdapter(config.task[len("gym_") :], config.action_repeat, config.seed + id)
        env = wrappers.TimeLimit(env, config.time_limit)
        env = wrappers.SelectAction(env, key="action")
        return wrappers.UUID(env)

    dreamer.make_env = make_env


# ---------------------------------------------------------------------------- main
def merged_defaults(ref: pathlib.Path, names) -> dict:
    """``defaults`` and the named blocks of the reference's configs.yaml, merged as its __main__ block
    does (with the safe loader that replaces the removed ``yaml.safe_load``)."""
    import ruamel.yaml as ruamel_yaml

    configs = ruamel_yaml.YAML(typ="safe", pure=True).load((ref / "configs.yaml").read_text())

    def recursive_update(base, update):
        for key, value in update.items():
            if isinstance(value, dict) and key in base:
                recursive_update(base[key], value)
            else:
                base[key] = value

    defaults = {}
    for name in ["defaults", *names]:
        recursive_update(defaults, configs[name])
    return defaults


def parse(argv, ref: pathlib.Path, tools):
    import ruamel.yaml as ruamel_yaml

    parser = argparse.ArgumentParser()
    parser.add_argument("--configs", nargs="+")
    parser.add_argument("--threads", type=int, default=1)
    args, remaining = parser.parse_known_args(argv)
    defaults = merged_defaults(ref, args.configs or [])
    # Nested keys as this library takes them (--encoder.mlp_units 128): the reference's command line
    # cannot set one field of a dict, so the harness sets it in the merged defaults.
    rest = []
    while remaining:
        token = remaining.pop(0)
        if token.startswith("--") and "." in token and remaining:
            outer, inner = token[2:].split(".", 1)
            defaults[outer][inner] = ruamel_yaml.safe_load(remaining.pop(0))
        else:
            rest.append(token)
    remaining = rest
    parser = argparse.ArgumentParser()
    for key, value in sorted(defaults.items(), key=lambda x: x[0]):
        arg_type = tools.args_type(value)
        parser.add_argument(f"--{key}", type=arg_type, default=arg_type(value))
    forced = ["--device", "cpu", "--compile", "False", "--parallel", "False", "--envs", "1"]
    return parser.parse_args([*remaining, *forced]), args.threads


@functools.lru_cache(maxsize=1)
def _malloc_trim():
    """glibc's ``malloc_trim``, or None where the C library has none (not glibc)."""
    import ctypes
    import ctypes.util

    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


def release_freed_memory() -> bool:
    """Return the heap's free pages to the system (glibc ``malloc_trim(0)``) -> whether it could."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True


def resumed_seconds(logdir: pathlib.Path) -> float:
    """Training seconds an earlier start of this run logged, or 0.0 for a fresh run.

    The reference resumes when ``latest.pt`` is in its logdir (weights, optimisers, and the replay
    episodes on disk; the work after that checkpoint is redone), and its logger appends to
    ``metrics.jsonl``; the last ``elapsed_seconds`` there was written just after that checkpoint, at
    the start of the chunk the earlier start did not finish."""
    import json

    metrics = logdir / "metrics.jsonl"
    if not (logdir / "latest.pt").exists() or not metrics.exists():
        return 0.0
    seconds = 0.0
    for line in metrics.read_text().splitlines():
        try:
            seconds = float(json.loads(line).get("elapsed_seconds", seconds))
        except (ValueError, AttributeError):  # a line cut by the kill that ended the earlier start
            continue
    return seconds


def main(argv=None) -> int:
    ref = reference_dir()
    if ref is None:
        print(f"error: dreamerv3-torch not found: {MISSING}", file=sys.stderr)
        return 2
    warnings.filterwarnings("ignore", category=FutureWarning)  # its torch.cuda.amp calls (off on CPU)
    warnings.filterwarnings("ignore", category=UserWarning)
    install_shims()
    sys.path.insert(0, str(ref))
    import torch

    import dreamer  # the reference's
    import envs.wrappers as wrappers
    import tools

    import networks

    # networks.MLP and tools.DiscDist take device="cuda" where a call omits it: the same default, cpu.
    for function in (networks.MLP.__init__, tools.DiscDist.__init__):
        function.__defaults__ = tuple("cpu" if d == "cuda" else d for d in function.__defaults__)
    os.environ["MUJOCO_GL"] = "egl"  # dreamer.py set osmesa at import; mujoco reads it when an env is built
    config, threads = parse(sys.argv[1:] if argv is None else argv, ref, tools)
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)
    patch_make_env(dreamer, wrappers)
    if config.task.startswith("dmc_") and not images_read(config):
        import envs.dmc as dmc

        skip_unread_renders(dmc)
    # Wall time in its metrics.jsonl (it logs none), for the curves over wall-clock time.
    earlier = resumed_seconds(pathlib.Path(config.logdir).expanduser())
    started, write = time.monotonic(), tools.Logger.write

    def timed_write(self, *args, **kwargs):
        self.scalar("elapsed_seconds", earlier + time.monotonic() - started)
        result = write(self, *args, **kwargs)
        release_freed_memory()  # once per log line: its heap would otherwise keep every freed buffer
        return result

    tools.Logger.write = timed_write
    dreamer.main(config)
    return 0


if __name__ == "__main__":
    sys.exit(main())
