# The paper's experiments, by name, for scripts/run_experiments.py:
#
#   python scripts/run_experiments.py --list                   # names and run counts
#   python scripts/run_experiments.py maze_porosity --dry-run  # every run and its exact command
#   python scripts/run_experiments.py dmc_small --workers 2    # run (resumes; finished runs are skipped)
#
# A run is (experiment, task, method, seed); its logdir is <root>/<experiment>/<task>/<method>/<seed>
# and its command is
#   <method.script> --configs <suite.blocks> <method.blocks> [--blocks ...] [--task T] --seed S --logdir L
#                   <suite.set> <task's set> <method.set> [--set ...] [--steps ...]
# (later --key value wins). Every experiment NAME also exists as NAME_small: the same tasks and
# methods on the suite's CPU-sized `small` blocks (configs.yaml: maze_small, cpu_bench), with the
# first three seeds and without the suite's `set` (no 24h budget).
#
# Ablations and sweeps are self-contained: they also list the reference methods their figures
# show (dreamer, plan). Those runs repeat the main experiment's command exactly; to reuse the main
# grid's runs instead, run only the new variants with --methods.

# What a method runs: a script, blocks appended after the suite's, --key value overrides, and
# steps_scale (a fraction of the run's resolved `steps`).
methods:
  dreamer:      {script: dreamer.py, blocks: [no_plan]}                 # base DreamerV3, no planner
  # base DreamerV3 with bfloat16 autocast on CPU (cpu_precision 16): fast only where the CPU has
  # native bf16 (avx512_bf16 or amx_bf16; on AVX2 it is several times slower than fp32). The parity
  # experiment runs it beside fp32 (issue 18: a deliberate difference is run both ways).
  dreamer_bf16: {script: dreamer.py, blocks: [no_plan], set: {cpu_precision: 16}}
  plan:         {script: dreamer.py}                                    # the paper's planner (use_plan: True is the default)
  plan2explore: {script: dreamer.py, blocks: [no_plan, plan2explore]}   # ensemble-disagreement baseline
  ppo:          {script: scripts/ppo.py}                                # model-free PPO (same CLI as dreamer.py)
  # "We run all MPC ablation variants for 90% of the normal experiments' step count" (Ablation Study).
  plan_mpc:     {script: dreamer.py, blocks: [plan_mpc], steps_scale: 0.9}
  # Meta-reward variants (rew_multiplier, ent_multiplier). The meta-head's PPO normalises advantages
  # per minibatch, so scaling both weights by the same factor keeps their balance and changes only
  # the critic's target scale (nearly the same training; smooth-L1 and Adam are not scale-equivariant):
  # meta_mix (0.5, 0.5) is the default (1.0, 1.0) on DMC and the maze. Crafter's default is entropy-only (0.0, 1.0) =
  # meta_entropy. Each suite below therefore lists `plan` (its default) plus the two other variants,
  # so that no two runs of an experiment are the same training.
  meta_entropy: {script: dreamer.py, blocks: [meta_entropy]}            # (0, 1)
  meta_reward:  {script: dreamer.py, blocks: [meta_reward]}             # (1, 0)
  meta_mix:     {script: dreamer.py, blocks: [meta_mix]}                # (0.5, 0.5)
  # Candidate count N (plan_choices); 256 is the default. "Very small candidate sets (e.g. N=16)
  # can reduce performance" (Appendix "Sensitivity to candidate count").
  plan_N16:     {script: dreamer.py, set: {plan_choices: 16}}
  plan_N64:     {script: dreamer.py, set: {plan_choices: 64}}
  plan_N256:    {script: dreamer.py, set: {plan_choices: 256}}
  # Meta horizon L (seq_length): the values of the paper's PPO sequence table (Appendix "Timing",
  # L in {2, 4, 8, 16}), and Crafter's default 32. DMC's default is 2, the maze's 8.
  plan_L2:      {script: dreamer.py, set: {seq_length: 2}}
  plan_L4:      {script: dreamer.py, set: {seq_length: 4}}
  plan_L8:      {script: dreamer.py, set: {seq_length: 8}}
  plan_L16:     {script: dreamer.py, set: {seq_length: 16}}
  plan_L32:     {script: dreamer.py, set: {seq_length: 32}}
  # Beyond the paper (its future work: curiosity for "long and short term novelty"): what a candidate's
  # uncertainty term is. `plan` scores the prior entropy; these score the Plan2Explore ensemble's
  # disagreement instead of it, or beside it; plan_p2e adds Plan2Explore's exploration actor as the
  # candidates' proposer to the latter (configs.yaml: score_disagreement, score_entropy_disagreement, plan_p2e).
  # The meta critic on standardised returns (meta_return_norm: not in the paper; planner/meta.py).
  plan_norm:    {script: dreamer.py, set: {meta_return_norm: True}}
  # The meta-head's PPO exactly as the paper lists it (configs.yaml's meta_paper: lambda 0.95, no KL stop,
  # raw input): the collapse of results/cpu/meta_collapse/, on the current code.
  meta_paper:   {script: dreamer.py, blocks: [meta_paper]}
  # A uniform random policy (the task actor never acts): Deep Sea's
  # dithering baseline, which finds the treasure in about 2^-N of its episodes.
  # Its world model trains at train_ratio 8 only: the updates cannot change what a uniform policy does.
  random:       {script: dreamer.py, blocks: [no_plan], set: {expl_behavior: random, train_ratio: 8}}
  score_disagreement:         {script: dreamer.py, blocks: [score_disagreement]}
  score_entropy_disagreement: {script: dreamer.py, blocks: [score_entropy_disagreement]}
  plan_p2e:                   {script: dreamer.py, blocks: [plan_p2e]}
  # Beyond the paper: the plan score's imagined steps weighted by the continue head's survival probability
  # (configs.yaml plan_continue); on Deep Sea H = 16 runs past the N-step episode.
  plan_continue:              {script: dreamer.py, blocks: [plan_continue]}
  # Replanning every step at the experiment's full budget (plan_mpc above runs the paper's 90%): the planner's
  # choice without a meta-head, with the paper's plain sum and with the continue weighting.
  mpc:                        {script: dreamer.py, blocks: [plan_mpc]}
  mpc_continue:               {script: dreamer.py, blocks: [plan_mpc, plan_continue]}

# A suite: its config blocks, the paper's seeds, overrides for every run, and its CPU-sized form.
suites:
  maze:
    blocks: [maze]                       # 350k steps (the paper: "approximate convergence for Dreamer")
    seeds: [0, 409, 412, 643, 996]
    small: {blocks: [maze, maze_small]}
  dmc:
    blocks: [dmc_vision]
    seeds: [0, 413, 604, 765, 891]
    set: {time_budget: 24h}              # "a fixed 24-hour wall-clock budget per method"
    small: {blocks: [dmc_vision, cpu_bench]}   # proprioceptive vectors instead of pixels, L = 2 kept
  crafter:
    blocks: [crafter]
    seeds: [0, 11, 413, 891, 920]
    set: {time_budget: 24h}
    # Crafter has no vector observation: cpu_bench's RSSM and heads, on pixels with a small CNN,
    # and Crafter's action_repeat 1 back (cpu_bench sets DMC's 2).
    small:
      blocks: [crafter, cpu_bench]
      set:
        action_repeat: 1
        encoder: {mlp_keys: '$^', cnn_keys: image, cnn_depth: 16}
        decoder: {mlp_keys: '$^', cnn_keys: image, cnn_depth: 16}

  # The maze at a scale base Dreamer learns on one CPU core (configs.yaml maze_cpu, results/cpu/).
  maze_cpu:
    blocks: [maze, maze_cpu]
    seeds: [0, 409, 412]
    set: {time_budget: 2h}   # one run per core of a 2-core machine; compare at --common_steps

  # bsuite's Deep Sea (configs.yaml deep_sea, sized for <= 20 core-minutes a run at N = 10; envs/bsuite_suite.py).
  deep_sea:
    blocks: [deep_sea]
    seeds: [0, 1, 2]

  # Base DreamerV3 beside dreamerv3-torch (scripts/parity.py runs both codes; results/parity/).
  # cpu_bench sizes; where this library's defaults differ from the reference's on purpose, the
  # reference's value: dyn_rec_depth 1 (the paper's listing: 2, see configs.yaml) and the reward head's
  # outscale 0 (the paper's listing: 1). No evaluation episodes: the curves are training returns.
  parity:
    blocks: [dmc_proprio, cpu_bench]
    seeds: [0, 1, 2]
    # cpu_precision 32: the `dreamer` rows are the fp32 comparison (dreamer_bf16 sets 16; the default, auto,
    # would pick per machine)
    set: {dyn_rec_depth: 1, reward_head.outscale: 0.0, action_repeat: 2, prefill: 1000, train_ratio: 256,
          log_every: 1000, eval_every: 1.0e+9, cpu_precision: 32}
  # The same pipeline in minutes (scripts/parity.py --smoke, tested in CI): tiny's model, one seed.
  parity_smoke:
    blocks: [dmc_proprio, tiny]
    seeds: [0]
    set: {dyn_rec_depth: 1, reward_head.outscale: 0.0, action_repeat: 2, steps: 600, log_every: 200,
          eval_every: 1.0e+9}

# An experiment: one or more groups, each a suite x tasks x methods (x the suite's seeds).
# tasks: a list of task names (each run gets --task NAME), or name: {overrides} (the suite's own
# task, e.g. the maze with its porosity).
experiments:
  maze_porosity:
    about: maze episode length across porosities (Figure "Episode lengths across porosity levels")
    groups:
      - suite: maze
        tasks:
          maze_p0:   {maze.porosity: 0.0}
          maze_p0.1: {maze.porosity: 0.1}
          maze_p0.2: {maze.porosity: 0.2}
          maze_p0.4: {maze.porosity: 0.4}
          maze_p0.6: {maze.porosity: 0.6}
          maze_p0.8: {maze.porosity: 0.8}
        methods: [dreamer, plan, plan2explore, ppo]

  maze_porosity_cpu:
    about: the planner against base Dreamer where base Dreamer learns (maze_cpu, results/cpu/; issue 17)
    groups:
      # The order is the campaign's: dreamer and plan first (the must), then the normalised meta
      # critic and MPC-style replanning; --methods picks a subset.
      - suite: maze_cpu
        tasks: {maze_p0.4: {maze.porosity: 0.4}}
        methods: [dreamer, plan, plan_norm, plan_mpc, plan2explore, ppo, meta_paper]
      - suite: maze_cpu
        tasks: {maze_p0: {maze.porosity: 0.0}}
        methods: [dreamer, plan]

  dmc:
    about: six DMC-vision tasks, 24h each (Figure "DMC-Vision learning curves")
    groups:
      - suite: dmc
        tasks: [dmc_cartpole_swingup, dmc_walker_walk, dmc_cheetah_run, dmc_reacher_hard,
                dmc_acrobot_swingup, dmc_hopper_hop]
        methods: [dreamer, plan, plan2explore]

  crafter:
    about: Crafter returns, 24h each (Figure "Episode returns during Crafter training")
    groups:
      - suite: crafter
        tasks: [crafter_reward]
        methods: [dreamer, plan, plan2explore]

  parity:
    about: base DreamerV3 against dreamerv3-torch, same settings and seeds (scripts/parity.py runs both codes)
    groups:
      - suite: parity
        tasks:
          # Pendulum-v1: 200-frame episodes (gymnasium's own limit), 20k frames
          pendulum: {task: gym_Pendulum-v1, steps: 2.0e+4, time_limit: 200}
          # The DMC proprio task, chosen over dmc_reacher_easy by a first 40k-frame run of each
          # (results/parity/README.md): 1000-frame episodes; 40k frames = 4,850 updates at train_ratio 256
          walker_stand: {task: dmc_walker_stand, steps: 4.0e+4}
        methods: [dreamer]
      # The same Pendulum runs in bf16 (scripts/parity.py gates them against the reference on a line
      # of their own): the same learning at a fraction of the time, on a CPU with native bf16?
      - suite: parity
        tasks:
          pendulum: {task: gym_Pendulum-v1, steps: 2.0e+4, time_limit: 200}
        methods: [dreamer_bf16]

  deep_sea:
    about: deep exploration on bsuite's Deep Sea, 500 episodes a run (a uniform random policy finds the treasure at N = 10 in ~40% of such runs, at N = 14 in ~3%)
    groups:
      - suite: deep_sea
        tasks:
          deep_sea_6: {task: bsuite_deep_sea_6, steps: 3000}      # 500 episodes of N steps
          deep_sea_10: {task: bsuite_deep_sea_10, steps: 5000}
          deep_sea_14: {task: bsuite_deep_sea_14, steps: 7000}
        methods: [dreamer, plan, plan2explore, random, plan_continue, mpc, mpc_continue]

  parity_smoke:
    about: scripts/parity.py --smoke, the parity pipeline on a tiny model in minutes
    groups:
      - suite: parity_smoke
        tasks:
          pendulum: {task: gym_Pendulum-v1, time_limit: 200}
        methods: [dreamer]

  ablate_mpc:
    about: MPC-style replanning at every step, 90% of the steps (Figure "ObjectNav / Crafter ablations")
    groups:
      # The paper does not say which porosity its maze ablation uses: the maze block's default, 0.
      - suite: maze
        tasks: {maze_p0: {maze.porosity: 0.0}}
        methods: [dreamer, plan, plan_mpc]
      - suite: crafter
        tasks: [crafter_reward]
        methods: [dreamer, plan, plan_mpc]

  ablate_meta_reward:
    about: meta reward entropy-only / reward-only / 50-50 (Figures "Crafter / DMC entropy/reward ablation")
    groups:
      # "representative DMC-Vision tasks": the four of the sensitivity sweeps.
      - suite: dmc
        tasks: [dmc_cartpole_swingup, dmc_walker_walk, dmc_hopper_hop, dmc_reacher_hard]
        methods: [dreamer, meta_entropy, meta_reward, plan]    # plan = (1, 1), trains as the 50/50 mix
      - suite: crafter
        tasks: [crafter_reward]
        methods: [dreamer, plan, meta_reward, meta_mix]        # plan = Crafter's entropy-only default

  sweep_choices:
    about: candidate count N (Appendix "Sensitivity to candidate count")
    groups:
      - suite: dmc
        tasks: [dmc_cartpole_swingup, dmc_walker_walk, dmc_hopper_hop, dmc_reacher_hard]
        methods: [plan_N16, plan_N64, plan_N256]
      - suite: crafter
        tasks: [crafter_reward]
        methods: [plan_N16, plan_N64, plan_N256]

  sweep_seq_length:
    about: meta horizon L (Appendix "Sensitivity to commitment / meta horizon")
    groups:
      - suite: dmc
        tasks: [dmc_cartpole_swingup, dmc_walker_walk, dmc_hopper_hop, dmc_reacher_hard]
        methods: [plan_L2, plan_L4, plan_L8, plan_L16]
      - suite: crafter
        tasks: [crafter_reward]
        methods: [plan_L2, plan_L4, plan_L8, plan_L16, plan_L32]

  ablate_score_source:
    about: plan scores' uncertainty term - prior entropy, ensemble disagreement, both; and the planner on Plan2Explore (beyond the paper)
    groups:
      # plan = prior entropy (the paper); dreamer and plan2explore are the references (no planner;
      # disagreement-driven exploration without one). The maze as ablate_mpc's, DMC as ablate_meta_reward's.
      - suite: maze
        tasks: {maze_p0: {maze.porosity: 0.0}}
        methods: [dreamer, plan2explore, plan, score_disagreement, score_entropy_disagreement, plan_p2e]
      - suite: dmc
        tasks: [dmc_cartpole_swingup, dmc_walker_walk, dmc_hopper_hop, dmc_reacher_hard]
        methods: [dreamer, plan2explore, plan, score_disagreement, score_entropy_disagreement, plan_p2e]
