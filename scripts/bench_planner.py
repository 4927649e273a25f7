"""Planner timing: the planning-call latency matrix, its compute floor, and the meta-head's PPO update.

    python scripts/bench_planner.py [--quick] [--device cpu|cuda] [--threads 1] [--out bench_planner.json]
    python scripts/bench_planner.py --configs dmc_vision --encoder.cnn_depth 32 --dyn_rec_depth 1   # reference sizes
    python scripts/bench_planner.py --configs maze maze_small --quick

Builds the world model and actor of ``--configs`` (default ``dmc_vision``) and any ``--key value``
overrides after them, exactly as ``dreamer.Dreamer`` does, with random weights: images of the
config's ``size`` for the image keys its encoder reads (``image``, and the maze's ``map``), and
``--action-dim`` actions (default: 3 for the maze, else 6 as DMC's walker). It times one planning
call (imagine N candidates x H steps from a posterior, score, argmax):

* the matrix H in {16, 8, 4, 2} x N in {256, ..., 2} (median of ``--repeats`` calls, after
  warm-up; on CUDA the call is the captured CUDA graph, synchronised before the clock stops);
* the floor: the call's floating-point operations (counted by ``FlopCounterMode``: the matmuls)
  divided by the peak matrix-multiply rate measured on the same device and thread count, and the
  ratio measured / floor;
* the meta-head's PPO update (``Planner.maybe_train``: GAE + num_epochs of minibatch PPO) for
  seq_length L in {16, 8, 4, 2}, at the paper's defaults, on a buffer of synthetic transitions.

Prints Markdown tables and writes everything as JSON to ``--out``. ``--quick``: H in {16, 4},
N in {256, 32, 2}, L in {8}, fewer repeats. ``--profile``: the top operators of one H=16, N=256 call.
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
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import models  # noqa: E402
import planner  # noqa: E402
from planner import precision as planner_precision  # noqa: E402
import replay as replay_lib  # noqa: E402
import tools  # noqa: E402
from planner.candidates import CandidateRollout  # noqa: E402

HORIZONS = (16, 8, 4, 2)
CHOICES = (256, 128, 64, 32, 16, 8, 4, 2)
SEQ_LENGTHS = (16, 8, 4, 2)
OBS_SHAPES = {"image": (64, 64, 3)}  # replaced in main() from the config
ACTION_DIM = 6


def obs_shapes(config) -> dict[str, tuple[int, int, int]]:
    """The image keys the config's encoder reads (of ``image`` and the maze's ``map``), at its size."""
    import re

    keys = [k for k in ("image", "map") if re.match(config.encoder.cnn_keys, k)]
    if not keys:
        raise tools.ConfigError("bench_planner times image models: encoder.cnn_keys matches neither image nor map")
    return {k: (int(config.size[0]), int(config.size[1]), 3) for k in keys}


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def build(config, device: torch.device):
    """World model and actor-critic as dreamer.Dreamer builds them (random weights), and a start state."""
    world_model = models.WorldModel(OBS_SHAPES, ACTION_DIM, config).to(device)
    behavior = models.ImagBehavior(world_model.rssm.feat_dim, ACTION_DIM, config).to(device)
    world_model.eval(), behavior.eval()
    with torch.no_grad():
        embed = world_model.encoder({k: torch.rand(1, *shape, device=device) for k, shape in OBS_SHAPES.items()})
        post, prior = world_model.rssm.obs_step(
            world_model.rssm.initial(1), torch.zeros(1, ACTION_DIM, device=device), embed, torch.ones(1, device=device)
        )
    return world_model, behavior, post, embed


def matmul_rate(device: torch.device, repeats: int) -> dict[str, float]:
    """Peak fp32 matrix-multiply rate (FLOP/s): the best of a few large GEMMs, and the rate of the
    planning call's most common shape ([256, 1024] x [1024, 1536], the GRU's)."""
    rates = {}
    shapes = {
        "square_2048": (2048, 2048, 2048),
        "tall_4096x1536x512": (4096, 1536, 512),
        "gru_256x1024x1536": (256, 1024, 1536),
    }
    for name, (m, k, n) in shapes.items():
        a, w = torch.randn(m, k, device=device), torch.randn(n, k, device=device)
        for _ in range(3):
            torch.nn.functional.linear(a, w)
        sync(device)
        times = []
        for _ in range(max(5, repeats)):
            start = time.perf_counter()
            torch.nn.functional.linear(a, w)
            sync(device)
            times.append(time.perf_counter() - start)
        rates[name] = 2.0 * m * k * n / min(times)
    rates["peak"] = max(rates[k] for k in shapes)
    return rates


def count_flops(rollout: CandidateRollout, world_model, behavior, post) -> int:
    eager = CandidateRollout(rollout.num_candidates, rollout.horizon, cuda_graph=False)
    counter = FlopCounterMode(display=False)
    with counter:
        eager(world_model.rssm, world_model.heads["reward"], behavior.actor, post)
    return int(counter.get_total_flops())


def time_call(rollout: CandidateRollout, world_model, behavior, post, device, repeats: int, warmup: int) -> list[float]:
    args = (world_model.rssm, world_model.heads["reward"], behavior.actor, post)
    for _ in range(warmup):
        rollout(*args)
    sync(device)
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = rollout(*args)
        sync(device)
        seconds.append(time.perf_counter() - start)
    assert result.plan_actions.shape == (rollout.horizon, ACTION_DIM)
    return seconds


def latency_matrix(
    world_model, behavior, post, device, horizons, choices, repeats, warmup, precision=32, cuda_graph=True
):
    cells = {}
    for H in horizons:
        for N in choices:
            rollout = CandidateRollout(N, H, precision=precision, cuda_graph=cuda_graph)
            seconds = time_call(rollout, world_model, behavior, post, device, repeats, warmup)
            cells[(H, N)] = {
                "median_s": statistics.median(seconds),
                "mean_s": statistics.fmean(seconds),
                "min_s": min(seconds),
                "std_s": statistics.pstdev(seconds),
                "graphed": rollout.graphed,
                "flops": count_flops(rollout, world_model, behavior, post),
            }
            print(f"  H={H:2d} N={N:3d}: {cells[(H, N)]['median_s'] * 1e3:9.2f} ms", file=sys.stderr)
    return cells


def ppo_update_times(config, world_model, device, seq_lengths, repeats):
    """Seconds of one Planner.maybe_train (GAE + PPO epochs) per seq_length, on synthetic data."""
    out = {}
    feat_dim, embed_dim = world_model.rssm.feat_dim, world_model.encoder.out_dim
    for L in seq_lengths:
        cfg = dict(config.to_dict(), seq_length=L)
        p = planner.Planner(cfg, feat_dim, embed_dim, ACTION_DIM, device)
        rng = np.random.default_rng(0)
        count = cfg["buffer_minimum"] + cfg["plan_update_size"] + L + 1
        obs = torch.randn(count, p.obs_dim, device=device)
        for t in range(count):
            p.buffer.add(
                obs[t],
                int(rng.integers(cfg["meta_action_quant"])),
                -1.6,
                bool(rng.random() < 0.5),
                bool(rng.random() < 0.1),
                float(rng.uniform(20, 60)),
                float(rng.normal()),
                (t + 1) % 250 == 0,
            )
        seconds = []
        for i in range(repeats):
            metrics = p.maybe_train(i * cfg["plan_train_every"])
            assert metrics, "no PPO update ran"
            seconds.append(metrics["plan_ppo_seconds"])
        out[L] = {
            "median_s": statistics.median(seconds),
            "minibatches": metrics["meta_minibatches"],
            "batch_size": metrics["meta_batch_size"],
        }
        print(f"  L={L:2d}: {out[L]['median_s']:.3f} s per update", file=sys.stderr)
    return out


def precision_check(world_model, behavior, starts: list, device, repeats: int, horizon=16, choices=256) -> dict:
    """bfloat16 (plan_precision 16) against fp32 at one H x N: both calls' median latency
    (interleaved, ``repeats`` each) and, over one bf16 call from each start state, how its
    scores and choice compare with fp32 scores of the same trajectories
    (:func:`planner.candidates.rescore_fp32`): the fraction of calls that pick the fp32 best,
    the regret and the largest score error, both in units of the call's candidate-score std."""
    from planner.candidates import rescore_fp32

    rssm, reward_head, actor = world_model.rssm, world_model.heads["reward"], behavior.actor
    rollouts = {p: CandidateRollout(choices, horizon, precision=p) for p in (32, 16)}
    seconds = {32: [], 16: []}
    for p, rollout in rollouts.items():
        for _ in range(2):
            rollout(rssm, reward_head, actor, starts[0])
    for i in range(repeats):
        for p, rollout in rollouts.items():
            sync(device)
            begin = time.perf_counter()
            rollout(rssm, reward_head, actor, starts[i % len(starts)])
            sync(device)
            seconds[p].append(time.perf_counter() - begin)
    agree, regret, error = [], [], []
    for start in starts:
        check = rescore_fp32(rssm, reward_head, start, rollouts[16](rssm, reward_head, actor, start))
        spread = float(check["scores"].std(correction=0)) or 1.0
        agree.append(float(check["agree"]))
        regret.append(float(check["regret"]) / spread)
        error.append(float(check["score_error"].abs().max()) / spread)
    return {
        "H": horizon,
        "N": choices,
        "fp32_median_s": statistics.median(seconds[32]),
        "bf16_median_s": statistics.median(seconds[16]),
        "calls": len(starts),
        "agreement": statistics.fmean(agree),
        "regret_over_std_mean": statistics.fmean(regret),
        "regret_over_std_max": max(regret),
        "score_error_over_std_max": max(error),
    }


def trained_starts(logdir: str, count: int, device):
    """A finished run's world model and actor, and ``count`` posteriors [1] filtered along its
    newest training episode at evenly spaced steps (real states instead of random ones)."""
    import dreamer

    config, agent, episodes = dreamer.load_run(pathlib.Path(logdir), str(device))
    wm = agent.world_model
    episode = episodes[-1]
    with torch.no_grad():
        data = wm.preprocess(agent.to_tensors(replay_lib.episode_batch(episode)))
        post, _ = wm.rssm.observe(wm.encoder(data), data["action"], data["is_first"])
    length = post["deter"].shape[1]
    steps = np.linspace(0, length - 1, count).round().astype(int)
    starts = [{k: v[:, t].contiguous() for k, v in post.items()} for t in steps]
    return config, wm, agent.behavior, starts, agent.action_dim


def markdown_matrix(cells, horizons, choices, key="median_s", scale=1e3, fmt="{:.2f}") -> str:
    lines = ["| H \\ N | " + " | ".join(str(n) for n in choices) + " |", "|---|" + "---|" * len(choices)]
    for H in horizons:
        row = [fmt.format(cells[(H, N)][key] * scale) for N in choices]
        lines.append(f"| {H} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def profile_call(world_model, behavior, post, device) -> None:
    from torch.profiler import profile

    rollout = CandidateRollout(256, 16, cuda_graph=False)
    args = (world_model.rssm, world_model.heads["reward"], behavior.actor, post)
    rollout(*args)
    with profile() as prof:
        rollout(*args)
        sync(device)
    sort = "self_cuda_time_total" if device.type == "cuda" else "self_cpu_time_total"
    print(prof.key_averages().table(sort_by=sort, row_limit=15))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--configs", nargs="*", default=["dmc_vision"])
    parser.add_argument("--device", default="auto", help="cpu, cuda or auto")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch's default)")
    parser.add_argument("--quick", action="store_true", help="a subset of the matrix and of L, fewer repeats")
    parser.add_argument("--repeats", type=int, default=0, help="timed calls per cell (default 7, quick 3)")
    parser.add_argument("--no-ppo", action="store_true", help="skip the PPO update timing")
    parser.add_argument("--profile", action="store_true", help="print the top operators of one H=16, N=256 call")
    parser.add_argument("--action-dim", type=int, default=0, help="action dimensions (default: 3 maze, else 6)")
    parser.add_argument(
        "--precision-calls",
        type=int,
        default=20,
        help="calls (start states) of the bf16-against-fp32 check; 0 skips it",
    )
    parser.add_argument(
        "--logdir",
        default="",
        help="a finished run: time and check its trained world model and actor, from posteriors "
        "along its newest episode, instead of random weights (its config replaces --configs)",
    )
    parser.add_argument("--out", default="bench_planner.json")
    args, overrides = parser.parse_known_args(argv)  # the rest: --key value config overrides
    global OBS_SHAPES, ACTION_DIM
    try:
        config = tools.load_config(args.configs, overrides)
        OBS_SHAPES = obs_shapes(config)
    except tools.ConfigError as error:
        sys.exit(f"error: {error}")
    ACTION_DIM = args.action_dim or (3 if config.task.startswith("maze") else 6)
    device = tools.resolve_device(args.device)  # CPU: flushes denormals, as training does
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    horizons, choices, seq_lengths = (HORIZONS, CHOICES, SEQ_LENGTHS)
    if args.quick:
        horizons, choices, seq_lengths = (16, 4), (256, 32, 2), (8,)
    repeats = args.repeats or (3 if args.quick else 7)

    if args.logdir:
        config, world_model, behavior, starts, ACTION_DIM = trained_starts(
            args.logdir, max(1, args.precision_calls), device
        )
        OBS_SHAPES = {k: tuple(v) for k, v in world_model.encoder.cnn_shapes.items()}
        post = starts[0]
    else:
        world_model, behavior, post, embed = build(config, device)
        starts = [post]

    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"cpu ({torch.get_num_threads()} threads)"
    print(f"# Planner benchmark: {' '.join(args.configs + overrides)} on {name}, torch {torch.__version__}")
    print(
        f"feat {world_model.rssm.feat_dim}, embed {world_model.encoder.out_dim}, action {ACTION_DIM}, "
        f"{repeats} timed calls per cell (median)\n",
        flush=True,
    )

    rates = matmul_rate(device, repeats)
    plan_precision = config.plan_precision
    if plan_precision == "auto":  # the matrix at the native choice; the bf16 section below times both
        plan_precision = 16 if planner_precision.native_bf16(device)[0] else 32
        print(
            f"plan_precision auto: the matrix in {'bf16' if plan_precision == 16 else 'fp32'} "
            f"({planner_precision.native_bf16(device)[1]})",
            file=sys.stderr,
        )
    print("computing the latency matrix ...", file=sys.stderr)
    cells = latency_matrix(
        world_model,
        behavior,
        post,
        device,
        horizons,
        choices,
        repeats,
        warmup=2,
        precision=plan_precision,
        cuda_graph=bool(config.plan_cuda_graph),
    )
    for cell in cells.values():
        cell["floor_s"] = cell["flops"] / rates["peak"]
        cell["ratio"] = cell["median_s"] / cell["floor_s"]

    print("## Planning-call latency (ms, median)\n")
    print(markdown_matrix(cells, horizons, choices))
    print("\n## Measured / floor (floor = matmul FLOPs / peak matmul rate)\n")
    print(markdown_matrix(cells, horizons, choices, key="ratio", scale=1.0, fmt="{:.2f}"))
    top = cells[(horizons[0], choices[0])]
    print(
        f"\nH={horizons[0]}, N={choices[0]}: {top['median_s'] * 1e3:.1f} ms; {top['flops'] / 1e9:.2f} GFLOP; "
        f"peak matmul {rates['peak'] / 1e9:.1f} GFLOP/s (GRU-shape GEMM {rates['gru_256x1024x1536'] / 1e9:.1f}) "
        f"-> floor {top['floor_s'] * 1e3:.1f} ms; measured/floor {top['ratio']:.2f}"
        f"{'; CUDA graph' if top['graphed'] else ''}",
        flush=True,
    )

    precision = {}
    if args.precision_calls:
        print("comparing bfloat16 with fp32 ...", file=sys.stderr)
        if len(starts) < args.precision_calls:  # random weights: one start state, fresh samples per call
            starts = starts * args.precision_calls
        precision = precision_check(world_model, behavior, starts, device, max(repeats, 5))
        p = precision
        print(
            f"\n## plan_precision 16 (bfloat16 autocast) against 32 at H={p['H']}, N={p['N']}"
            f"{' (trained: ' + args.logdir + ')' if args.logdir else ' (random weights)'}\n"
        )
        print(
            "| fp32 ms | bf16 ms | speed-up | same choice as fp32 | regret / score std (mean, max) | "
            "max score error / score std |"
        )
        print("|---|---|---|---|---|---|")
        print(
            f"| {p['fp32_median_s'] * 1e3:.1f} | {p['bf16_median_s'] * 1e3:.1f} | "
            f"{p['fp32_median_s'] / p['bf16_median_s']:.2f}x | {p['agreement']:.2f} of {p['calls']} calls | "
            f"{p['regret_over_std_mean']:.3f}, {p['regret_over_std_max']:.3f} | {p['score_error_over_std_max']:.3f} |",
            flush=True,
        )

    ppo_times = {}
    if not args.no_ppo:
        print("\ntiming the meta-head PPO update ...", file=sys.stderr)
        ppo_times = ppo_update_times(config, world_model, device, seq_lengths, max(1, repeats // 2))
        d = config
        print(
            f"\n## Meta-head PPO update (s, median; {d['num_epochs']} epochs x minibatches of "
            f"{d['sub_batch_size']} on the newest {d['plan_update_size']} transitions)\n"
        )
        print("| L | " + " | ".join(str(L) for L in seq_lengths) + " |")
        print("|---|" + "---|" * len(seq_lengths))
        print("| s/update | " + " | ".join(f"{ppo_times[L]['median_s']:.3f}" for L in seq_lengths) + " |")

    if args.profile:
        print("\n## Profile of one H=16, N=256 call (eager)\n")
        profile_call(world_model, behavior, post, device)

    result = {
        "device": name,
        "configs": args.configs,
        "overrides": overrides,
        "torch": torch.__version__,
        "repeats": repeats,
        "matmul_rate_flops": rates,
        "plan_precision": plan_precision,
        "logdir": args.logdir or None,
        "latency": [{"H": H, "N": N, **cell} for (H, N), cell in cells.items()],
        "precision_check": precision,
        "ppo_update": [{"L": L, **v} for L, v in ppo_times.items()],
    }
    pathlib.Path(args.out).write_text(json.dumps(result, indent=1))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
