"""The planning call (N candidates x H steps, score reward + prior entropy, argmax)
written as a plain loop on dreamerv3-torch's own RSSM, actor and reward head (random weights):
the "plain loop" figure beside this library's CandidateRollout. Reference code as bench_ref.py says.

  python scripts/reference/bench_ref_plan.py [--threads 2] [--cnn_depth 32] [--dyn_rec_depth 1]
"""

import argparse
import statistics
import sys
import time
import types

sys.argv, _argv = sys.argv[:1], sys.argv[1:]
import bench_ref as br  # noqa: E402  (stubs gym, imports the reference; after the argv swap)
import gymnasium  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

p = argparse.ArgumentParser()
for k in (
    "cnn_depth",
    "dyn_rec_depth",
    "dyn_deter",
    "dyn_hidden",
    "dyn_stoch",
    "dyn_discrete",
    "units",
    "batch_size",
    "batch_length",
):
    p.add_argument(f"--{k}", type=int, default=None)
p.add_argument("--threads", type=int, default=2)
p.add_argument("--repeats", type=int, default=7)
p.add_argument("--H", type=int, default=16)
p.add_argument("--N", type=int, default=256)
h = p.parse_args(_argv)
torch.set_flush_denormal(True)
torch.set_num_threads(h.threads)
config = br.build_config(h)
br.tools.set_seed_everywhere(0)
H_, W_ = config.size
obs_space = gymnasium.spaces.Dict(
    {
        "image": gymnasium.spaces.Box(0, 255, (H_, W_, 3), dtype=np.uint8),
        "is_first": gymnasium.spaces.Box(0, 1, (1,), dtype=bool),
        "is_last": gymnasium.spaces.Box(0, 1, (1,), dtype=bool),
        "is_terminal": gymnasium.spaces.Box(0, 1, (1,), dtype=bool),
    }
)
act_space = gymnasium.spaces.Box(-1.0, 1.0, (config.num_actions,), dtype=np.float32)
agent = br.dreamer.Dreamer(obs_space, act_space, config, types.SimpleNamespace(step=0), dataset=None)
agent.requires_grad_(False)
agent.eval()
wm, actor = agent._wm, agent._task_behavior.actor
dyn, reward_head = wm.dynamics, wm.heads["reward"]


def plan(start):
    state = {k: v.expand(h.N, *v.shape[1:]) for k, v in start.items()}
    feats, ents = [], []
    for _ in range(h.H):
        action = actor(dyn.get_feat(state)).sample()
        state = dyn.img_step(state, action)
        feats.append(dyn.get_feat(state))
        ents.append(dyn.get_dist(state).entropy())
    rewards = reward_head(torch.stack(feats)).mode().squeeze(-1)
    return (rewards + torch.stack(ents)).sum(0).argmax()


with torch.inference_mode():
    embed = wm.encoder({"image": torch.rand(1, 1, H_, W_, 3)})[:, 0]
    start, _ = dyn.obs_step(dyn.initial(1), torch.zeros(1, config.num_actions), embed, torch.ones(1, dtype=torch.bool))
    for _ in range(2):
        plan(start)
    times = []
    for _ in range(h.repeats):
        t = time.perf_counter()
        plan(start)
        times.append(time.perf_counter() - t)
print(
    f"RESULT dreamerv3-torch planning loop H={h.H} N={h.N}: median {statistics.median(times) * 1e3:.1f} ms, "
    f"min {min(times) * 1e3:.1f} ms ({h.repeats} calls, threads {h.threads}, cnn_depth {config.encoder['cnn_depth']}, "
    f"rec_depth {config.dyn_rec_depth}, deter {config.dyn_deter})"
)
