"""Timing harness: one training update of NM512/dreamerv3-torch on CPU, for side-by-side figures.

The reference code is not in this repository. It is imported from $DREAMERV3_TORCH when that is
set, else from third_party/dreamerv3-torch in the repository (``scripts/get_reference.sh``; the same
lookup as run_ref.py), an unmodified copy of NM512/dreamerv3-torch. The figures in
results/bench/performance.md used models.py, networks.py, tools.py, dreamer.py and exploration.py
at commit 7433d1e87747ff574cdeffb5820f2a2647d212bd, configs.yaml at 2c7a81a0e2f5f0c7659ba73b0ddbedf2a7e2ecf4,
parallel.py at 12ed21e06daa0a6a9e13298b15b8e2d519102a0e and envs/wrappers.py at
a6ad1321984b87ed6de6b09043593a06b95eccfe.
The only deviation is an import stub for the legacy `gym` package, which
dreamer.py -> envs/wrappers.py imports at module level (no env is built here).

Usage:
  python scripts/reference/bench_ref.py [--threads 1] [--iters 5] [--warmup 1]
      [--cnn_depth 32] [--dyn_rec_depth 1] [--dyn_deter 512] [--dyn_hidden 512]
      [--dyn_stoch 32] [--dyn_discrete 32] [--units 512]
      [--batch_size 16] [--batch_length 64]
(every size flag defaults to the reference's defaults+dmc_vision value)
"""

import argparse
import pathlib
import statistics
import sys
import time
import types
import warnings

import numpy as np

# the reference uses torch.cuda.amp.* APIs (disabled on CPU) that emit FutureWarnings
warnings.filterwarnings("ignore", category=FutureWarning)

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import run_ref  # noqa: E402  (beside this file: where the reference is, its configs merged)

REF = run_ref.reference_dir()
if REF is None:
    sys.exit(f"error: dreamerv3-torch not found: {run_ref.MISSING}")

# ---------------------------------------------------------------------------
# Import stub: envs/wrappers.py does `import gym` and subclasses gym.Wrapper at
# import time.  No environment is constructed, so a minimal fake module is
# enough.  (gymnasium's spaces are used for the observation/action spaces.)
# ---------------------------------------------------------------------------
import gymnasium  # noqa: E402  (after the stubs above)

_gym_stub = types.ModuleType("gym")


class _StubWrapper:
    def __init__(self, env):
        self.env = env


_gym_stub.Wrapper = _StubWrapper
_gym_stub.spaces = gymnasium.spaces
sys.modules.setdefault("gym", _gym_stub)

sys.path.insert(0, str(REF))

import torch  # noqa: E402

import tools  # noqa: E402  (reference)
import dreamer  # noqa: E402  (reference; provides Dreamer)


def build_config(h):
    """defaults + dmc_vision, exactly like dreamer.py's __main__ block."""
    defaults = run_ref.merged_defaults(REF, ["dmc_vision"])
    parser = argparse.ArgumentParser()
    for key, value in sorted(defaults.items(), key=lambda x: x[0]):
        arg_type = tools.args_type(value)
        parser.add_argument(f"--{key}", type=arg_type, default=arg_type(value))
    config = parser.parse_args([])

    # Harness overrides.
    config.device = "cpu"
    config.compile = False
    config.precision = 32
    for key in (
        "dyn_rec_depth",
        "dyn_deter",
        "dyn_hidden",
        "dyn_stoch",
        "dyn_discrete",
        "units",
        "batch_size",
        "batch_length",
    ):
        val = getattr(h, key)
        if val is not None:
            setattr(config, key, val)
    if h.cnn_depth is not None:
        config.encoder["cnn_depth"] = h.cnn_depth
        config.decoder["cnn_depth"] = h.cnn_depth

    # Same derived fields as dreamer.main().
    config.steps //= config.action_repeat
    config.eval_every //= config.action_repeat
    config.log_every //= config.action_repeat
    config.time_limit //= config.action_repeat
    config.num_actions = 6  # DMC walker
    return config


def make_batch(rng, config):
    B, T = config.batch_size, config.batch_length
    H, W = config.size
    is_first = np.zeros((B, T), dtype=bool)
    is_first[:, 0] = True
    return {
        "image": rng.integers(0, 256, size=(B, T, H, W, 3), dtype=np.uint8),
        "action": rng.uniform(-1.0, 1.0, size=(B, T, config.num_actions)).astype(np.float32),
        "reward": rng.standard_normal((B, T)).astype(np.float32),
        "discount": np.ones((B, T), dtype=np.float32),
        "is_first": is_first,
        "is_last": np.zeros((B, T), dtype=bool),
        "is_terminal": np.zeros((B, T), dtype=bool),
    }


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--cnn_depth", type=int, default=None)
    p.add_argument("--dyn_rec_depth", type=int, default=None)
    p.add_argument("--dyn_deter", type=int, default=None)
    p.add_argument("--dyn_hidden", type=int, default=None)
    p.add_argument("--dyn_stoch", type=int, default=None)
    p.add_argument("--dyn_discrete", type=int, default=None)
    p.add_argument("--units", type=int, default=None)
    p.add_argument("--batch_size", type=int, default=None)
    p.add_argument("--batch_length", type=int, default=None)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--iters", type=int, default=5)
    p.add_argument("--warmup", type=int, default=1)
    h = p.parse_args()

    torch.set_flush_denormal(True)
    torch.set_num_threads(h.threads)

    config = build_config(h)
    tools.set_seed_everywhere(config.seed)

    print("=== dreamerv3-torch (NM512) CPU training-update benchmark ===")
    print(
        f"torch {torch.__version__}, threads={torch.get_num_threads()}, "
        f"device={config.device}, compile={config.compile}, precision={config.precision}"
    )
    print(
        "sizes: "
        f"cnn_depth={config.encoder['cnn_depth']} (enc) / {config.decoder['cnn_depth']} (dec), "
        f"dyn_rec_depth={config.dyn_rec_depth}, dyn_deter={config.dyn_deter}, "
        f"dyn_hidden={config.dyn_hidden}, dyn_stoch={config.dyn_stoch}, "
        f"dyn_discrete={config.dyn_discrete}, units={config.units}, "
        f"batch_size={config.batch_size}, batch_length={config.batch_length}, "
        f"imag_horizon={config.imag_horizon}, image={tuple(config.size)}x3, "
        f"num_actions={config.num_actions}"
    )
    print(
        f"heads: actor={config.actor['layers']}x{config.units} ({config.actor['dist']}), "
        f"critic={config.critic['layers']}x{config.units} ({config.critic['dist']}), "
        f"reward={config.reward_head['layers']}, cont={config.cont_head['layers']}, "
        f"encoder mlp_keys={config.encoder['mlp_keys']!r} cnn_keys={config.encoder['cnn_keys']!r}"
    )

    H, W = config.size
    obs_space = gymnasium.spaces.Dict(
        {
            "image": gymnasium.spaces.Box(0, 255, (H, W, 3), dtype=np.uint8),
            "is_first": gymnasium.spaces.Box(0, 1, (1,), dtype=bool),
            "is_last": gymnasium.spaces.Box(0, 1, (1,), dtype=bool),
            "is_terminal": gymnasium.spaces.Box(0, 1, (1,), dtype=bool),
        }
    )
    act_space = gymnasium.spaces.Box(-1.0, 1.0, (config.num_actions,), dtype=np.float32)

    # Same construction as dreamer.main(): Dreamer(...).to(device); requires_grad_(False).
    logger = types.SimpleNamespace(step=0)  # Dreamer.__init__ only reads logger.step
    agent = dreamer.Dreamer(obs_space, act_space, config, logger, dataset=None).to(config.device)
    agent.requires_grad_(requires_grad=False)
    n_wm = sum(p.numel() for p in agent._wm.parameters())
    n_actor = sum(p.numel() for p in agent._task_behavior.actor.parameters())
    n_value = sum(p.numel() for p in agent._task_behavior.value.parameters())
    print(f"params: world_model={n_wm:,} actor={n_actor:,} value={n_value:,}")

    rng = np.random.default_rng(0)
    batches = [make_batch(rng, config) for _ in range(h.warmup + h.iters)]

    for i in range(h.warmup):
        t0 = time.perf_counter()
        agent._train(batches[i])  # == Dreamer._train: wm._train then behavior._train
        print(f"warmup {i}: {time.perf_counter() - t0:.3f} s")

    times = []
    for i in range(h.iters):
        data = batches[h.warmup + i]
        t0 = time.perf_counter()
        agent._train(data)
        dt = time.perf_counter() - t0
        times.append(dt)
        print(f"iter {i}: {dt:.3f} s")

    m = agent._metrics
    last = {
        k: float(np.mean(np.asarray(v[-1])))
        for k, v in m.items()
        if k in ("model_loss", "image_loss", "actor_loss", "value_loss")
    }
    print("last losses:", {k: round(v, 4) for k, v in last.items()})
    if times:
        print(
            f"RESULT dreamerv3-torch update: median {statistics.median(times):.3f} s, "
            f"min {min(times):.3f} s over {len(times)} iters "
            f"(warmup {h.warmup}, threads {h.threads}, "
            f"B={config.batch_size}, T={config.batch_length})"
        )


if __name__ == "__main__":
    main()
