# One source of truth. `python dreamer.py --configs a b --key value` merges `defaults`, then the
# blocks a and b in order, then the command line (nested keys as --actor.lr 3e-5).
#
# Units. Keys marked [frames] count environment frames (policy steps x action_repeat), as the
# papers report them; dreamer.py divides them by action_repeat once, at start-up. Keys marked
# [steps] count policy steps (one agent decision, one replay entry).
#
# Keys of the paper's listing that nothing in this library reads are left out on purpose:
#   Q (listed, never used by dreamerv3-torch either), parallel and envs (one env, no vectorising),
#   offline_traindir/offline_evaldir, traindir/evaldir (the logdir layout is fixed), reset_every,
#   debug, grayscale, actor.temp, video_pred_log (video_every replaces it).

defaults:
  # --- run
  logdir: null               # where the run lives; rerunning on the same logdir resumes
  seed: 0
  deterministic_run: False   # torch.use_deterministic_algorithms (slower; for bit-exact reruns)
  steps: 1e6                 # [frames] total environment frames to train for
  time_budget: null          # wall-clock limit: training stops at whichever of steps and this comes first;
                             # 24h, 90m, 3600s, 1h30m or seconds; null or 0 = none. A resumed run counts the
                             # time already spent (checkpoint counter `elapsed`). The paper: 24h on DMC and Crafter
  eval_every: 1e4            # [frames] evaluate every this many frames
  eval_episode_num: 10       # episodes per evaluation (actor mode, no exploration)
  log_every: 1e4             # [frames] write scalars every this many frames
  checkpoint_every: 1e4      # [frames] checkpoint every this many frames (and on exit)
  memory_warn_factor: 2.0    # warn once when resident memory passes this x its size after prefill, plus the
                             # replay's growth (metrics memory_rss_gib, replay_gib); 0 = never
  video_every: 5e4           # [frames] TensorBoard videos and images every this many frames (visualize.py:
                             # open-loop predictions, the planner's best/worst candidates, the latest episode
                             # with its replans, its prior entropy and the maze's first-visit map); 0 = off.
                             # 5e4, not dreamerv3-torch's every log (1e4): one set is ~2 MB of GIFs and ~1.5
                             # CPU-s (maze maze_small), so 7 sets per 350k-step maze run (14 MB, not 70) and 20
                             # per 1M-frame DMC run show the model's progress and keep event files small
  video_batch: 4             # replayed sequences side by side in the open-loop videos
  device: auto               # auto = cuda when present, else cpu
  compile: True              # torch.compile the update functions on CUDA (CPU stays eager: compiling takes too long)
  precision: 16              # 16 = bfloat16 autocast on CUDA; ignored on CPU (see cpu_precision)
  cpu_precision: auto        # auto, 32 (fp32 updates on CPU) or 16 (bfloat16 autocast there too: matmuls and convs
                             # in bf16, losses fp32). 16 is 1.5-2.3x faster at dmc_vision sizes on an AMX CPU, ~1.15x
                             # at cpu_bench, nothing at maze_small, slower on tiny and several times slower on a CPU
                             # without native bf16 (emulated). Three bf16 Pendulum seeds learn as fp32's
                             # (results/parity/). auto: fp32 unless /proc/cpuinfo lists amx_bf16 or avx512_bf16;
                             # there, one timed world-model + actor-critic forward/backward in each precision at
                             # start, and bf16 only if 10% faster (planner/precision.py). Printed once, logged as
                             # `cpu_precision`; ignored on CUDA (see precision)

  # --- environment
  task: dmc_walker_walk      # suite_task: dmc_<domain>_<task>, crafter_reward, maze
  size: [64, 64]             # image observation height, width
  action_repeat: 2           # env frames per policy step
  time_limit: 1000           # [frames] episode truncation (DMC ends at 1000 frames itself)
  camera: null               # DMC camera id; null = 0, or 2 for quadruped
  render_fast: False         # DMC: no shadows/multisampling (about 5x faster render; pixels differ)
  prefill: 2500              # [steps] random-policy steps before training starts
  crafter: {area: [64, 64], view: [9, 9]}   # Crafter world size and visible grid, in cells
  maze:                      # the MiniWorld maze explorer (envs/maze.py); distances in world units
    num_rows: 8
    num_cols: 8
    room_size: 3.0           # cell side
    porosity: 0.0            # probability of removing each wall the backtracker left closed
    use_map: True            # the `map` observation (visited cells, position, heading)
    forward_step: 0.15       # distance per step at |action| = 1
    back_fraction: 0.5       # a backward step covers this fraction of a forward one
    strafe_step: 0.15
    turn_step: 15.0          # degrees per step at |action| = 1
    baseline_reward: -10.0   # per step (the paper's [-T, 0] return range does not follow; see envs/maze.py)
    blur: 3                  # b: exploration counts new map cells in the b x b square (Delta / b^2 when b > 1)
    proximity_range: 10.0    # boxes within this distance d give (range - d)^2 * proximity_mul
    proximity_offset: 0.0    # s in d = distance - (r_agent + r_box + s)
    proximity_mul: 0.03
    goal_reward: 50.0        # for each of the first two boxes
    final_goal_reward: 150.0 # for the third box (ends the episode)
    reward_scale: 1.0        # multiplies the whole reward
  reward_EMA: True           # normalise returns by an EMA of their 5th-95th percentile range

  # --- world model
  dyn_hidden: 512            # RSSM hidden units (input and output layers of the GRU)
  dyn_deter: 512             # deterministic state size h
  dyn_stoch: 32              # number of latent variables z
  dyn_discrete: 32           # classes per latent (0 = Gaussian latents of size dyn_stoch)
  dyn_rec_depth: 2           # GRU applications per step: depth 2 is h = GRU(x, GRU(x, h_prev)), the cell
                             # refining h on the same input. Differs from dreamerv3-torch, the code the paper
                             # forked: there depth 2 is GRU(GRU(x, h_prev), h_prev) (feeding h back as the input,
                             # only when dyn_hidden == dyn_deter; its own comment says it is not right)
  dyn_mean_act: none         # Gaussian latents: activation on the mean (none, tanh5)
  dyn_std_act: sigmoid2      # Gaussian latents: std activation (softplus, sigmoid, sigmoid2)
  dyn_min_std: 0.1           # Gaussian latents: floor on the std
  grad_heads: [decoder, reward, cont]  # heads whose loss trains the representation. The paper's
                             # listing adds `entropy`; left out so the world-model loss stays DreamerV3's
                             # (the entropy head still trains, on a detached h_t)
  units: 512                 # hidden units of the reward/continue/actor/critic MLPs
  act: SiLU                  # activation of every network (a torch.nn name)
  norm: True                 # layer norm in every hidden layer
  encoder: {mlp_keys: '$^', cnn_keys: image, act: SiLU, norm: True, cnn_depth: 64, kernel_size: 4, minres: 4, mlp_layers: 5, mlp_units: 1024, symlog_inputs: True}
  # vector_dist: symlog_mse (DreamerV3) or binary (a Bernoulli per entry, for 0/1 vectors: the deep_sea block)
  decoder: {mlp_keys: '$^', cnn_keys: image, act: SiLU, norm: True, cnn_depth: 32, kernel_size: 4, minres: 4, mlp_layers: 5, mlp_units: 1024, cnn_sigmoid: False, image_dist: mse, vector_dist: symlog_mse, outscale: 1.0}
  # outscale 1.0 is the paper's listing; dreamerv3-torch uses 0.0 (zero-initialised output: an
  # exactly-zero initial reward). With 1.0 the untrained head is a random +-0.1-0.3 reward landscape
  # that the dynamics-gradient actor follows for hundreds of updates on small problems.
  reward_head: {layers: 2, dist: symlog_disc, loss_scale: 1.0, outscale: 1.0}
  cont_head: {layers: 2, loss_scale: 1.0, outscale: 1.0}
  entropy_head: {layers: 2, loss_scale: 1.0, outscale: 1.0}  # predicts KL(q || p) of a step from h_t (models.py)
  dyn_scale: 0.5             # KL balancing: weight of KL(sg(post) || prior), trains the prior
  rep_scale: 0.1             # KL balancing: weight of KL(post || sg(prior)), trains the encoder
  kl_free: 1.0               # free bits: each KL term is clipped below at this many nats
  weight_decay: 0.0          # Adam(W) weight decay of the world model
  unimix_ratio: 0.01         # uniform mix into every latent categorical
  initial: learned           # initial RSSM state: learned (tanh of a parameter) or zeros

  # --- training
  batch_size: 16
  batch_length: 64
  train_ratio: 512           # replayed steps per policy step: one update every batch_size*batch_length/train_ratio steps
  pretrain: 100              # updates run once when training starts
  max_nonfinite_updates: 10  # an update with a non-finite loss or gradient is skipped; this many in a row stop the run
  model_lr: 1e-4
  opt_eps: 1e-8
  grad_clip: 1000            # world-model gradient-norm clip
  dataset_size: 1000000      # [steps] FIFO replay capacity
  opt: adam                  # only adam

  # --- actor-critic
  # actor.lr 0 freezes the actor at its initial weights (the learning test's control: the rest still trains)
  actor: {layers: 2, dist: normal, entropy: 3e-4, unimix_ratio: 0.01, std: learned, min_std: 0.1, max_std: 1.0, lr: 3e-5, eps: 1e-5, grad_clip: 100.0, outscale: 1.0}
  critic: {layers: 2, dist: symlog_disc, slow_target: True, slow_target_update: 1, slow_target_fraction: 0.02, lr: 3e-5, eps: 1e-5, grad_clip: 100.0, outscale: 0.0}
  discount: 0.997
  discount_lambda: 0.95
  imag_horizon: 15
  imag_gradient: dynamics    # dynamics (backprop through the model), reinforce, or both. reinforce is
                             # log pi(a) x the advantage / max(1, S), the return scale (DreamerV3 paper
                             # v2 and its JAX code, for every action type); dreamerv3-torch's reinforce
                             # uses the raw target - value (it predates that revision: its issue #64)
  imag_gradient_mix: 0.0     # with imag_gradient both: weight of the dynamics gradient, 1 - mix of
                             # reinforce (dreamerv3-torch's and DreamerV2's meaning)
  eval_state_mean: False     # evaluation uses the latent's mean instead of a sample

  # --- exploration
  expl_behavior: greedy      # greedy (the task actor), random, or plan2explore (exploration.py). With use_plan
                             # False (the plan2explore block) Plan2Explore's actor acts; with use_plan True (the
                             # plan_p2e block) it proposes the planner's candidates
  expl_until: 0              # [frames] act with expl_behavior before this frame, with the task actor from it on;
                             # 0 = expl_behavior always. Evaluation always uses the task actor (its mode)
  # Plan2Explore (Sekar et al. 2020): an ensemble predicts disag_target disag_offset steps ahead from the
  # posterior feature; its spread is the exploration actor-critic's reward. The ensemble's optimiser is
  # the world model's (AdamW with model_lr, opt_eps, weight_decay, grad_clip); its actor-critic uses actor/critic.
  disag_target: stoch        # what the ensemble predicts: stoch (z, S*K), deter (h), embed (encoder output) or feat (z and h)
  disag_log: True            # intrinsic reward = log of the ensemble std (else the std itself)
  disag_models: 10           # ensemble members (at least 2)
  disag_offset: 1            # predict the target this many [steps] ahead (0 = the same step)
  disag_layers: 4            # hidden layers of each member
  disag_units: 400           # hidden units of each member (layer norm and act as every network)
  disag_action_cond: False   # members also see the action taken at the input step
  expl_intr_scale: 1.0       # weight of the disagreement in the exploration reward
  expl_extr_scale: 0.0       # weight of the reward head's prediction (the task reward) in the exploration reward

  # --- the entropy-seeking planner (planner/; the paper's plan_behavior keys)
  use_plan: True             # wrap the training policy with the planner; False = base Dreamer
  eval_plan: False           # evaluation episodes plan too (with the training meta-head's weights)
  plan_max_horizon: 16       # H: imagined steps per candidate = the plan's length in actions
  plan_choices: 256          # N: candidates per planning call, imagined in one batched forward per step
  plan_reward_weight: 1.0    # lambda_r in the plan score sum(lambda_r * r_hat + lambda_H * H)
  plan_entropy_weight: 1.0   # lambda_H
  plan_entropy_source: prior # H of a candidate step: prior (H(p(z|h))), head (the entropy head's KL prediction)
                             # or disagreement (the Plan2Explore ensemble's, disag_* keys, about where the step's
                             # action leads from its state; the ensemble is trained on the replay as Plan2Explore's)
  plan_novelty_weight: 0.0   # >= 0, beyond the paper: lambda_N of a third score term lambda_N * disagreement (the
                             # ensemble's, as above) beside reward and H; > 0 trains the ensemble. Not with
                             # plan_entropy_source disagreement (it would count the disagreement twice)
  plan_continue_weight: False # beyond the paper: weight each imagined step's score by the continue head's probability
                             # that the imagined episode is still running (DreamerV3's weighting of imagined steps,
                             # no discount); False = the paper's plain sum, which scores steps past the episode's end
                             # as fully as the rest (H = 16 > N on Deep Sea: results/deep_sea/)
  plan_mpc: False            # replan at every step (MPC style): no meta-head, no PPO
  plan_cuda_graph: True      # on CUDA, capture the planning call as a CUDA graph (falls back to eager)
  plan_precision: auto       # auto, 32 (fp32 planning call) or 16 (bfloat16 autocast: matmuls in bf16, scores fp32).
                             # 16 trades a score error of <= 7% of the candidates' score std (the chosen plan was
                             # fp32's in every one of 20 calls, trained maze_small and random dmc_vision weights)
                             # for ~2x speed where matmuls dominate (dmc_vision sizes on an AMX CPU); at maze_small
                             # sizes it gains nothing, and on a CPU without native bf16 (AVX2 only) it was 5.7x
                             # slower. auto: bf16 on a CUDA GPU that supports it; on a CPU with amx_bf16 or
                             # avx512_bf16, bf16 only if a timed call at start is 10% faster; fp32 otherwise. The
                             # choice is printed at start and logged as `plan_precision` (planner/precision.py)
  meta_action_quant: 5       # meta-head categorical over p in linspace(0, 1, 5); replan iff u < p^2
  seq_length: 8              # L: meta reward = L/2 * sum_{t..t+L} (rew_multiplier * r + ent_multiplier * H)
  rew_multiplier: 1.0        # weight of the env reward in the meta reward
  ent_multiplier: 1.0        # weight of the prior entropy in the meta reward
  num_cells: 256             # hidden units of the meta actor and critic (separate 2-layer MLPs)
  lr: 0.001                  # Adam learning rate of the meta-head (the paper's listing: 0.003, block meta_paper)
  meta_return_norm: False    # the meta critic learns returns standardised by an EMA of their mean/std
                             # (not in the paper: meta rewards are ~1e3-1e4 per step, see planner/meta.py)
  buffer_size: 32768         # meta-transition FIFO capacity
  buffer_minimum: 512        # no PPO update before this many transitions have a meta reward
  plan_train_every: 32       # [steps] one PPO update every this many policy steps
  plan_update_size: 32       # transitions per PPO update: the newest with a meta reward, and any older one
                             # no update has trained on (an episode end readies its last L at once; 0 = all stored)
  num_epochs: 30             # PPO epochs per update
  sub_batch_size: 64         # PPO minibatch size
  clip_epsilon: 0.2
  gamma: 0.99                # GAE discount
  lmbda: 0.0                 # GAE lambda (the paper's listing: 0.95, block meta_paper). The meta reward already
                             # sums L + 1 steps; GAE(0.95) over it left a choice 1/15 of its own advantage and,
                             # centred over 32 consecutive steps, credited it with the wrong sign (results/cpu/meta_head/)
  entropy_eps: 0.1           # meta policy entropy bonus
  # Beyond the paper's listing (it gives none of these; they are ordinary parts of PPO: CleanRL's and
  # Stable-Baselines3's target_kl, observation normalisation, gradient clipping). With the listing alone
  # the meta policy became deterministic within ~100 updates in every maze_cpu run (results/cpu/
  # meta_collapse/). The defaults here, lr and lmbda are the combination chosen on the known-answer
  # bandits of results/cpu/meta_head/ (3 seeds on a maze run's stream: both known answers in 3 of 3 at the
  # stream's input scale, the listing none); block meta_paper is the listing alone, for the collapse.
  meta_obs_norm: False       # standardise the PPO input by running per-feature mean/std (clip 10), frozen during an
                             # update, checkpointed with the head. Off: with Adam a step moves a logit by ~lr x the
                             # input's L1 norm, which standardising 3,334 features raises (the bandits learnt worse)
  meta_target_kl: 0.001      # trust region of one update: the policy's epochs stop once its exact KL from the policy
                             # the update started from exceeds this (the critic finishes its epochs); 0 = off. Each
                             # update moves the policy by about this much, signal or noise (advantages standardised per
                             # minibatch), so where the choice changes nothing it random-walks: on the maze-stream
                             # bandit 0.005 and 0.002 dipped below 1.0 nats, 0.001 did not (results/cpu/meta_head/)
  meta_kl_overshoot: backtrack # the step that goes past meta_target_kl: backtrack (keep the largest fraction of it
                             # within the target, a TRPO-style line search) or undo (restore it: where every first step
                             # overshoots, e.g. at 10x input, the policy never moves)
  meta_kl_states: 512        # the trust region also bounds the KL averaged over the newest this many stored states
                             # (0: the update's window alone, whose 32 states left the policy free to move by 10x the
                             # target elsewhere: scripts/studies/meta_kl_where.py)
  meta_max_grad_norm: 0.5    # clip the meta actor's and critic's gradient norm; 0 = off
  meta_advantage: reward     # the meta policy's advantage: gae (GAE on the critic's values, the listing, block
                             # meta_paper) or reward (the meta reward itself, an L + 1-step return already, standardised
                             # per minibatch). On the maze-stream bandit the critic's share of GAE (std 423-1118 in a
                             # window) drowned a choice worth <= 6 (results/cpu/meta_head/); the critic still learns
                             # and logs its explained variance
  # The listing's num_meta_action_lwr ("used in CategoricalSpec") has no meaning given in the paper: left out.

  # --- the model-free PPO baseline (scripts/ppo.py; Dreamer ignores this block). The paper gives no PPO
  # settings; defaults are CleanRL's ppo_atari (pixels; Huang et al. 2022, "The 37 implementation details
  # of PPO") with ppo_continuous_action's Gaussian head and reward scaling. Observation keys: encoder.cnn_keys
  # and encoder.mlp_keys, as for Dreamer. One env: a rollout is rollout_length steps of that env.
  ppo:
    rollout_length: 1024     # [steps] policy steps per update (ppo_atari's batch: 128 steps x 8 envs)
    epochs: 4                # passes over each rollout (ppo_atari update_epochs)
    minibatch_size: 256      # samples per gradient step (ppo_atari: 4 minibatches of the 1024-step batch)
    lr: 2.5e-4               # Adam learning rate (ppo_atari)
    anneal_lr: True          # decay lr linearly to 0 over steps // rollout_length updates (ppo_atari)
    adam_eps: 1e-5           # Adam epsilon (CleanRL; Huang et al. detail "Adam epsilon 1e-5")
    clip: 0.1                # surrogate clip epsilon (ppo_atari; ppo_continuous_action uses 0.2)
    entropy_coef: 0.01       # entropy bonus weight (ppo_atari; ppo_continuous_action uses 0.0)
    value_coef: 0.5          # value loss weight (CleanRL)
    value_loss: mse          # mse = 0.5 * squared error (CleanRL, without value clipping) or smooth_l1
    gamma: 0.99              # discount (CleanRL)
    lmbda: 0.95              # GAE lambda (CleanRL)
    normalize_advantage: True  # zero-mean unit-std advantages per minibatch (CleanRL norm_adv)
    max_grad_norm: 0.5       # global gradient-norm clip; 0 = none (CleanRL)
    reward_norm: True        # divide rewards by the running std of the discounted return (gymnasium NormalizeReward, ppo_continuous_action)
    reward_clip: 10.0        # clip scaled rewards to +-this (NormalizeReward's companion clip in ppo_continuous_action)
    init_log_std: 0.0        # continuous actions: initial log std of the state-independent Gaussian (ppo_continuous_action)
    cnn_depth: 32            # Nature CNN channels: depth, 2 depth, 2 depth (32 -> 32, 64, 64 as in ppo_atari)
    cnn_units: 512           # ReLU units after the conv stack (ppo_atari)
    mlp_layers: 2            # vector keys: ReLU layers (ppo_continuous_action: 2, with tanh)
    mlp_units: 64            # vector keys: units per layer (ppo_continuous_action)

dmc_vision:
  steps: 1e6
  action_repeat: 2
  train_ratio: 512
  seq_length: 2              # the paper's L for short-horizon control
  encoder: {mlp_keys: '$^', cnn_keys: image}
  decoder: {mlp_keys: '$^', cnn_keys: image}

dmc_proprio:
  steps: 5e5
  action_repeat: 2
  train_ratio: 512
  encoder: {mlp_keys: '.*', cnn_keys: '$^'}
  decoder: {mlp_keys: '.*', cnn_keys: '$^'}

crafter:
  task: crafter_reward
  steps: 1e6
  action_repeat: 1
  time_limit: 10000          # [frames] Crafter's own episode length
  train_ratio: 512
  dyn_hidden: 1024
  dyn_deter: 4096
  units: 1024
  encoder: {mlp_keys: '$^', cnn_keys: image, cnn_depth: 96, mlp_layers: 5, mlp_units: 1024}
  decoder: {mlp_keys: '$^', cnn_keys: image, cnn_depth: 96, mlp_layers: 5, mlp_units: 1024}
  actor: {layers: 5, dist: onehot, std: none}
  critic: {layers: 5}        # the paper's listing says `value:`, a key dreamerv3-torch never reads
  reward_head: {layers: 5}
  cont_head: {layers: 5}
  entropy_head: {layers: 5}
  imag_gradient: reinforce
  seq_length: 32             # the paper's L for long-horizon Crafter
  rew_multiplier: 0.0        # Crafter's meta reward is entropy-only
  ent_multiplier: 1.0

maze:
  task: maze
  steps: 3.5e5               # the paper trains mazes for 350k steps
  action_repeat: 1
  time_limit: 4096           # [frames]
  encoder: {mlp_keys: '$^', cnn_keys: 'image|map'}
  decoder: {mlp_keys: '$^', cnn_keys: 'image|map'}
  seq_length: 8              # the paper's L for navigation

# CPU-sized blocks (scripts/run_experiments.py's `_small` experiments; README "Reproducing the paper").
# cpu_bench: vector observations (DMC's proprioceptive keys, as dmc_proprio) and a 128-unit model.
# With dmc_vision first (`--configs dmc_vision cpu_bench`) it keeps DMC's L = 2 and reads no pixels.
cpu_bench:
  steps: 3e4
  action_repeat: 2
  train_ratio: 512
  eval_every: 5e3
  eval_episode_num: 3
  dyn_hidden: 128
  dyn_deter: 128
  dyn_stoch: 16
  dyn_discrete: 16
  units: 128
  encoder: {mlp_keys: '.*', cnn_keys: '$^', mlp_layers: 2, mlp_units: 128}
  decoder: {mlp_keys: '.*', cnn_keys: '$^', mlp_layers: 2, mlp_units: 128}

# maze_small: a 4x4 maze at 32x32 (image and map: the map is drawn on a size x size grid) that one
# CPU thread trains in about 40 minutes. Use it on top of maze: `--configs maze maze_small`.
# Sized from `OMP_NUM_THREADS=1 dreamer.py --configs maze maze_small --steps 2000` and `--steps 4000`:
# after the 1000 random prefill steps, 0.09 CPU-seconds per step (11 steps/s; one update per 16 steps
# at ~1 s each, the planner's N = 256, H = 16 calls at ~40% of steps): 25k steps ~ 38 min + evals.
# The paper's default DreamerV3 update (16 x 64 batch, train_ratio 512) would cost 1 s every 2 steps.
maze_small:
  steps: 2.5e4
  time_limit: 500            # [frames]
  size: [32, 32]
  maze: {num_rows: 4, num_cols: 4}
  eval_every: 5e3
  eval_episode_num: 3
  log_every: 1e3             # 25 points per curve (world model, meta-head, planner), not 2 as at 1e4
  dyn_hidden: 128
  dyn_deter: 128
  dyn_stoch: 16
  dyn_discrete: 16
  units: 128
  encoder: {cnn_depth: 16, minres: 4}
  decoder: {cnn_depth: 16, minres: 4}
  batch_length: 32
  train_ratio: 32
  prefill: 1000              # [steps] two random episodes
  pretrain: 20

# maze_cpu: the maze at a scale where base Dreamer can learn on one CPU core (issue 17, results/cpu/
# sizing.md records every configuration tried). On top of maze: `--configs maze maze_cpu`. It keeps the
# paper's task (image and map observations, the four reward terms, three boxes, porosity) and its
# ratios where maze_small broke them:
# - 3x3 cells, steps twice MiniWorld's (0.3 units, 30 degrees: a cell in ~10 steps): a scripted
#   depth-first tour that knows the maze enters every cell in ~115 steps and walks back to its start
#   in ~190 (scripts/cpu/tour_probe.py), so the 300-step limit is ~1.6 tours (the paper's 8x8: 2,730
#   steps against 4,096, 1.5 tours; maze_small's 4x4: 0.77 tours);
# - proximity_range 3.75: the paper's 10 units are 0.39 of its 25.75-unit maze; 0.39 of this 9.5-unit
#   maze is 3.7 (10 units lit the whole of it: maze_small's bars were nearly always on);
# - baseline_reward -1, not -10: the appendix states both "-10 per step" and a return in [-T, 0]; the
#   latter is -1 per step. At -10 a new-ground step's exploration reward (~0.25) is 0.011 in symlog,
#   a 14th of a two-hot bin (0.157), and the critic's ~-3,300 values resolve only to ~15%; at -1 it
#   is 0.13, most of a bin (results/cpu/sizing.md measures what the reward head makes of it).
# The model and the update are sizing row s5 of results/cpu/sizing.md, the closest of five rows to the
# learning bar (none met it within 150 core-minutes; the file says why): batch 8 x 32 at train_ratio 32,
# 32 x 16 latents and CNN depth 32 (the map's reconstruction then beats repeating the last frame), and
# the DreamerV3 revision's REINFORCE actor loss. A run is bounded by time: experiments.yaml's
# maze_porosity_cpu gives each a 2 h time_budget (s5: 84k steps, 10.4k updates in 2 h on one core of
# a fast machine) and compares methods at equal steps (plot.py / headline.py --common_steps).
maze_cpu:
  steps: 1e5
  time_limit: 300            # [frames] ~1.6 tours of a 3x3 maze at forward_step 0.3
  size: [32, 32]
  maze: {num_rows: 3, num_cols: 3, forward_step: 0.3, strafe_step: 0.3, turn_step: 30.0,
         proximity_range: 3.75, baseline_reward: -1.0}
  eval_every: 5e3
  eval_episode_num: 3
  log_every: 1e3
  dyn_hidden: 128
  dyn_deter: 128
  dyn_stoch: 32
  dyn_discrete: 16
  units: 128
  encoder: {cnn_depth: 32, minres: 4}
  decoder: {cnn_depth: 32, minres: 4}
  batch_size: 8
  batch_length: 32
  train_ratio: 32            # one update every 8 steps (256 replayed steps each)
  imag_gradient: reinforce   # DreamerV3 (paper v2) for every action type; backprop through the model
                             # pinned every row's actor mode at the bounds within ~1k updates
  prefill: 1500              # [steps] five random episodes
  pretrain: 100

# deep_sea: bsuite's Deep Sea (envs/bsuite_suite.py; task bsuite_deep_sea_<N> or bsuite_deep_sea/<index>).
# Observations are the one-hot cell as `vector`; two discrete actions; an episode is exactly N steps.
# Sized by measurement (results/deep_sea/README.md), one thread of a 2-core AMD EPYC (AVX2), 2026-12-21,
# 1,000-step runs at N = 10 read by scripts/studies/deep_sea.py:
# - the decoder's likelihood: with DreamerV3's symlog_mse the 100-entry one-hot loses at most ~0.5 by
#   predicting its mean, less than encoding the cell costs in KL; the posterior never encoded it (next cell
#   right 10% of steps, only the null end: at lr 1e-4 and at 1e-3). binary (a Bernoulli per entry) learns it.
# - the learning rates: Adam moves a weight about lr per update, and a run has ~2,500 updates, not
#   DreamerV3's 1e5+: at model_lr 1e-4 the binary decoder had not even learnt the cells' marginal after 500
#   updates (loss 15.9 nats); at 1e-3 the next cell one step ahead was right 71% of steps. The actor and
#   critic: 3e-4 (DreamerV3: 3e-5) for the same reason.
# - time: an update takes ~0.3 s and a step with the planner ~56 ms, so train_ratio 128 (one update every
#   2 steps) makes 5,000 steps (500 episodes at N = 10) ~18 core-minutes, inside the 20 a run may take.
# - Plan2Explore's ensemble at the defaults (10 x 4 x 400 units) made an update ~5.8 s (the block's own:
#   ~0.5 s, same load); at 10 x 2 x 64, as the world model's own MLPs, ~1.1 s (scripts/bench_update.py
#   --configs deep_sea plan2explore, 4 processes on the 2 cores): ~2x a base run, the exploration
#   actor-critic being a second one trained in imagination, as Plan2Explore's is.
deep_sea:
  task: bsuite_deep_sea_10
  steps: 5000                # [frames] 500 episodes at N = 10 (experiments.yaml sets 500 N per size)
  time_limit: 100            # [frames] >= N for every size of bsuite's sweep (10-50): the env ends each episode itself, after N steps
  action_repeat: 1
  log_every: 500             # [frames] 50 episodes at N = 10
  encoder: {mlp_keys: 'vector', cnn_keys: '$^', mlp_layers: 2, mlp_units: 64}
  decoder: {mlp_keys: 'vector', cnn_keys: '$^', mlp_layers: 2, mlp_units: 64, vector_dist: binary}
  actor: {dist: onehot, std: none, lr: 3e-4}
  critic: {lr: 3e-4}
  model_lr: 1e-3
  dyn_hidden: 64
  dyn_deter: 64
  dyn_stoch: 16
  dyn_discrete: 16
  units: 64
  batch_size: 16
  batch_length: 16           # [steps] longer than an episode (N + 1 stored steps at N <= 14)
  train_ratio: 128           # replayed steps per policy step: one update every 2 steps
  prefill: 100               # [steps] ten random episodes at N = 10
  eval_every: 1e9            # the training episodes are the measurement (bsuite counts them)
  disag_layers: 2            # Plan2Explore's ensemble, sized as the world model's MLPs (see above)
  disag_units: 64

# Baselines and ablations; combine with a suite block, e.g. --configs dmc_vision plan_mpc.
no_plan: {use_plan: False}                               # base Dreamer
plan2explore: {expl_behavior: plan2explore, use_plan: False}  # Plan2Explore baseline (base Dreamer + disagreement exploration)
plan_mpc: {plan_mpc: True}                               # replan at every step (the paper's "MPC style")
meta_paper: {lr: 0.003, lmbda: 0.95, meta_obs_norm: False, meta_target_kl: 0.0, meta_max_grad_norm: 0.0,
             meta_advantage: gae}
                             # the paper's PPO listing alone (lr 3e-3, GAE 0.95, raw input, no KL stop, no
                             # clipping): reproduces the meta-head's collapse
meta_entropy: {rew_multiplier: 0.0, ent_multiplier: 1.0} # meta reward from entropy only
meta_reward: {rew_multiplier: 1.0, ent_multiplier: 0.0}  # meta reward from the env reward only
meta_mix: {rew_multiplier: 0.5, ent_multiplier: 0.5}     # 50/50: on DMC and the maze the same balance as
                             # the default 1.0/1.0, so the paper's "50/50 mixture" IS the default there. With
                             # advantages normalised per PPO minibatch, halving both only rescales the critic's
                             # targets (smooth-L1 and Adam are not scale-equivariant, so runs differ slightly;
                             # not a distinct ablation). Distinct on Crafter, whose default is entropy-only (0/1)
score_reward: {plan_entropy_weight: 0.0}                 # plans scored by predicted reward only
score_entropy: {plan_reward_weight: 0.0}                 # plans scored by prior entropy only
score_entropy_head: {plan_entropy_source: head}          # plans scored by the entropy head's prediction
score_disagreement: {plan_entropy_source: disagreement}  # plans scored by reward and the ensemble's disagreement
                             # instead of the prior entropy (beyond the paper: its future-work remark on novelty)
score_entropy_disagreement: {plan_novelty_weight: 1.0}   # reward + prior entropy + disagreement (the ensemble's)
# plan_p2e: the planner on top of Plan2Explore ("long and short term novelty", the paper's future work). The
# exploration actor (trained on the ensemble's disagreement) proposes the candidates while it acts (expl_until),
# the task actor after; the planner scores them by reward, prior entropy and the same ensemble's disagreement.
plan_p2e: {expl_behavior: plan2explore, use_plan: True, plan_novelty_weight: 1.0}
plan_continue: {plan_continue_weight: True}  # imagined steps weighted by the continue head's survival (beyond the paper)

# A model small enough that a 1,000-step run takes about a minute on 2 CPU cores: for tests and
# smoke runs, not for results.
tiny:
  steps: 2000
  eval_every: 1e9
  eval_episode_num: 1
  log_every: 500
  checkpoint_every: 1000
  video_every: 0             # no videos unless a test turns them on
  prefill: 100
  time_limit: 200
  compile: False
  plan_precision: 32         # tests compare planning calls across machines: no timing-dependent choice
  cpu_precision: 32          # and updates: fp32 on every machine (auto would time bf16 on a native-bf16 CPU)
  render_fast: True          # tests and smoke runs: 5x faster frames
  dyn_hidden: 32
  dyn_deter: 32
  dyn_stoch: 4
  dyn_discrete: 4
  dyn_rec_depth: 1
  units: 32
  encoder: {cnn_depth: 4, mlp_layers: 1, mlp_units: 32}
  decoder: {cnn_depth: 4, mlp_layers: 1, mlp_units: 32}
  actor: {layers: 1}
  critic: {layers: 1}
  reward_head: {layers: 1}
  cont_head: {layers: 1}
  entropy_head: {layers: 1}
  batch_size: 4
  batch_length: 16
  train_ratio: 32
  pretrain: 2
  imag_horizon: 5
  dataset_size: 100000
  plan_choices: 16
  plan_max_horizon: 4
  buffer_minimum: 32
  plan_train_every: 16
  num_epochs: 2
  sub_batch_size: 16
  num_cells: 16
  ppo: {rollout_length: 128, minibatch_size: 32, cnn_depth: 8, cnn_units: 64}  # scripts/ppo.py: updates within a few hundred steps
  disag_layers: 2
  disag_units: 32
