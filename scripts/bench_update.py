"""Time one full training update (world model + actor-critic) for any config on this device.

    python scripts/bench_update.py --configs dmc_vision [--iters 10] [--warmup 2] [--out u.json] [--key value ...]
    python scripts/bench_update.py --configs dmc_vision --cpu_precision 16     # bfloat16 autocast on CPU
    python scripts/bench_update.py --configs dmc_vision --profile 3            # + where 3 updates spend their time

Builds the agent for the config's task (the env is constructed for its spaces only; no frame is
rendered) and trains on random uint8 batches of ``batch_size x batch_length``. Prints the median
seconds per update and updates/s, the update's FLOPs and the floor they imply at this device's
fp32 matmul rate; ``--out`` writes the same as JSON, with the warm-up updates' seconds (on CUDA
with ``--compile True`` the first one includes compiling).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import time

import numpy as np
import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import dreamer  # noqa: E402
import envs  # noqa: E402
import tools  # noqa: E402


def random_batch(obs_space, action_space, batch: int, length: int, rng: np.random.Generator):
    data = {}
    for key, space in obs_space.spaces.items():
        if space.dtype == np.uint8:
            data[key] = rng.integers(0, 256, (batch, length, *space.shape), dtype=np.uint8)
        else:
            data[key] = rng.standard_normal((batch, length, *space.shape)).astype(np.float32)
    data["action"] = rng.uniform(-1, 1, (batch, length, action_space.shape[0])).astype(np.float32)
    data["reward"] = rng.standard_normal((batch, length)).astype(np.float32)
    data["is_first"] = np.zeros((batch, length), np.float32)
    data["is_first"][:, 0] = 1.0
    data["is_last"] = np.zeros((batch, length), np.float32)
    data["is_terminal"] = np.zeros((batch, length), np.float32)
    return data


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--configs", nargs="*", default=[])
    parser.add_argument("--iters", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--out", default="", help="also write the figures as JSON here")
    parser.add_argument(
        "--profile",
        type=int,
        default=0,
        metavar="N",
        help="after timing, profile N updates: the top ops by self time and the matmuls' share",
    )
    args, rest = parser.parse_known_args(argv)
    config = tools.load_config(args.configs, rest)
    device = tools.resolve_device(config.device)
    tools.set_seed(config.seed)
    schedule = dreamer.Schedule.from_config(config)
    env = envs.make_env(config.task, dreamer.env_config(config, schedule), seed=config.seed)
    agent = dreamer.Dreamer(env.observation_space, env.action_space, config, device)
    rng = np.random.default_rng(config.seed)
    batch = random_batch(env.observation_space, env.action_space, config.batch_size, config.batch_length, rng)
    seconds, warmup_seconds = [], []
    for i in range(args.warmup + args.iters):
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        metrics = agent.update(batch)
        float(metrics["model_loss"])  # wait for the device
        (seconds if i >= args.warmup else warmup_seconds).append(time.perf_counter() - start)
    median = statistics.median(seconds)
    params = sum(p.numel() for p in agent.parameters())
    flops = count_flops(agent, batch)
    rate = matmul_rate(device)
    print(
        f"configs {' '.join(args.configs) or 'defaults'} on {device} ({torch.get_num_threads()} threads), "
        f"{params / 1e6:.1f}M parameters, batch {config.batch_size}x{config.batch_length}, compile {config.compile}"
    )
    print(
        f"median {median:.3f} s/update ({1.0 / median:.2f} updates/s) over {len(seconds)} updates; "
        f"min {min(seconds):.3f} s, max {max(seconds):.3f} s"
    )
    print(
        f"{flops / 1e12:.2f} TFLOP per update; matmul rate here {rate / 1e9:.0f} GFLOP/s -> floor "
        f"{flops / rate:.2f} s/update; measured/floor {median / (flops / rate):.2f}"
    )
    if args.profile:
        profile(agent, batch, args.profile)
    if args.out:
        name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
        result = {
            "configs": args.configs,
            "overrides": rest,
            "device": name,
            "threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "compile": bool(config.compile and device.type == "cuda"),
            "precision": config.precision if device.type == "cuda" else agent.cpu_precision,
            "precision_setting": config.precision if device.type == "cuda" else config.cpu_precision,
            "batch": [config.batch_size, config.batch_length],
            "parameters": params,
            "median_s": median,
            "min_s": min(seconds),
            "max_s": max(seconds),
            "seconds": seconds,
            "warmup_seconds": warmup_seconds,
            "flops": flops,
            "matmul_rate_flops": rate,
            "floor_s": flops / rate,
            "measured_over_floor": median / (flops / rate),
        }
        pathlib.Path(args.out).write_text(json.dumps(result, indent=1))
        print(f"wrote {args.out}")


def profile(agent, batch, updates: int, rows: int = 12) -> None:
    """Print the ops of ``updates`` updates by self time (torch.profiler) and the share of the
    matrix multiplies (``mm``, ``addmm``, ``bmm``, convolutions) in it."""
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if torch.cuda.is_available() else [])
    with torch_profile(activities=activities) as prof:
        for _ in range(updates):
            float(agent.update(batch)["model_loss"])
    averages = prof.key_averages()
    print(averages.table(sort_by="self_cpu_time_total", row_limit=rows))
    total = sum(e.self_cpu_time_total for e in averages)
    matmul = sum(
        e.self_cpu_time_total
        for e in averages
        if e.key in ("aten::mm", "aten::addmm", "aten::bmm", "aten::mkldnn_convolution", "aten::convolution_backward")
    )
    print(f"matmuls and convolutions: {100 * matmul / max(total, 1e-9):.0f}% of the self CPU time of {updates} updates")


def count_flops(agent, batch) -> float:
    """Floating-point operations of one update (matmuls and convolutions, forward and backward)."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        agent.update(batch)
    return float(counter.get_total_flops())


def matmul_rate(device: torch.device, size: int = 2048, repeats: int = 10) -> float:
    """Best-case fp32 matrix-multiply FLOP/s on this device (the floor's denominator)."""
    a = torch.randn(size, size, device=device)
    b = torch.randn(size, size, device=device)
    a @ b
    if device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(repeats):
        a @ b
    if device.type == "cuda":
        torch.cuda.synchronize()
    return 2 * size**3 * repeats / (time.perf_counter() - start)


if __name__ == "__main__":
    main()
