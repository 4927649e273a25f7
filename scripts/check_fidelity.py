"""Measure two RSSM behaviours against dreamerv3-torch's rules, before and after the fidelity fixes.

    python scripts/check_fidelity.py [--configs dmc_vision] [--batch 16] [--length 64]

1. Window start. dreamerv3-torch marks the first step of every sampled replay window
   ``is_first``, so the filter starts from the initial state with a zero action. The reference
   is built here by hand from the RSSM's parts (initial state, zero action, GRU step, posterior);
   "old" is this library's earlier rule (initial state with the window's real previous action),
   "now" is ``RSSM.observe`` as it is. Printed: mean and max |deter - deter_reference| at a few steps.
2. Posterior input layer. dreamerv3-torch initialises one Linear on ``cat(h, embed)``; this
   library splits it in two. Printed: the std of the weights on h and on embed for the reference
   (one fused layer's std), the old separate initialisation and the current one, and the share of
   the layer's pre-activation variance that comes from h on the filtered states.

Same weights and the same random numbers for every variant (the seed is reset before each).
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys

import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
import models  # noqa: E402
import networks  # noqa: E402
import tools  # noqa: E402


def reference_filter(rssm: networks.RSSM, embed, action, seed: int, zero_first_action: bool):
    """deter ``[B, T, D]`` from a hand-written filter loop starting at the initial state."""
    torch.manual_seed(seed)
    batch, length = embed.shape[:2]
    embed_proj = rssm.obs_embed(embed)
    state = rssm.initial(batch)
    deters = []
    for t in range(length):
        prev_action = action[:, t]
        if t == 0 and zero_first_action:
            prev_action = torch.zeros_like(prev_action)
        x = rssm.img_in(torch.cat([state["stoch"].flatten(1), prev_action], -1))
        deter = state["deter"]
        for _ in range(rssm.rec_depth):
            deter = rssm.cell(x, deter)
        state = rssm._posterior(deter, embed_proj[:, t])
        deters.append(deter)
    return torch.stack(deters, 1)


def h_share(rssm: networks.RSSM, deter, embed) -> float:
    """Share of var(W_h h + W_e e) that the h term has (the two are nearly uncorrelated)."""
    var_h = rssm.obs_deter(deter).var().item()
    var_e = rssm.obs_embed(embed).var().item()
    return var_h / (var_h + var_e)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--configs", nargs="*", default=["dmc_vision"])
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--length", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_flush_denormal(True)
    config = tools.load_config(args.configs)
    torch.manual_seed(args.seed)
    shapes = {"image": (*config.size, 3)}
    wm = models.WorldModel(shapes, 6, config)
    rssm = wm.rssm
    gen = torch.Generator().manual_seed(args.seed)
    with torch.no_grad():
        image = torch.rand(args.batch, args.length, *shapes["image"], generator=gen)
        embed = wm.encoder({"image": image})
        action = torch.rand(args.batch, args.length, 6, generator=gen) * 2 - 1
        is_first = torch.zeros(args.batch, args.length)
        reference = reference_filter(rssm, embed, action, args.seed, zero_first_action=True)
        old = reference_filter(rssm, embed, action, args.seed, zero_first_action=False)
        torch.manual_seed(args.seed)
        now = rssm.observe(embed, action, is_first)[0]["deter"]

    print(
        f"1. window start ({' '.join(args.configs)}: deter {rssm.deter}, batch {args.batch}x{args.length}); "
        f"mean (max) |deter - reference|"
    )
    print("   t      old rule            now")
    for t in (0, 1, 2, 4, 8, 16, 32, args.length - 1):
        if t < args.length:
            d_old = (old[:, t] - reference[:, t]).abs()
            d_now = (now[:, t] - reference[:, t]).abs()
            print(
                f"   {t:<5d}  {d_old.mean().item():.4f} ({d_old.max().item():.3f})  "
                f"{d_now.mean().item():.1e} ({d_now.max().item():.1e})"
            )

    fan_avg = (rssm.deter + wm.encoder.out_dim + rssm.obs_deter.out_features) / 2
    ref_std = math.sqrt(1.0 / fan_avg)
    current = (rssm.obs_deter.weight.std().item(), rssm.obs_embed.weight.std().item())
    share_now = h_share(rssm, reference, embed)
    with torch.no_grad():
        for layer in (rssm.obs_deter, rssm.obs_embed):  # the earlier rule: each from its own fans
            networks.init_hidden_(layer)
    separate = (rssm.obs_deter.weight.std().item(), rssm.obs_embed.weight.std().item())
    with torch.no_grad():
        share_old = h_share(rssm, reference, embed)
    print(f"2. posterior input layer (h {rssm.deter}, embed {wm.encoder.out_dim} -> {rssm.obs_deter.out_features})")
    print(f"   reference (one fused layer): std {ref_std:.4f} on h and on embed")
    print(
        f"   old (separate layers):       std {separate[0]:.4f} on h, {separate[1]:.4f} on embed; "
        f"h share of pre-activation variance {share_old:.2f}"
    )
    print(
        f"   now:                         std {current[0]:.4f} on h, {current[1]:.4f} on embed; "
        f"h share of pre-activation variance {share_now:.2f}"
    )


if __name__ == "__main__":
    main()
