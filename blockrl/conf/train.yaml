# blockrl-train: TD3 + HER on frozen slots (paper Sec. 4.2, App. A.3, Table 6; ECRL's setup).
#   blockrl-train encoder=state policy=bt env.num_objects=1 scale=tiny frames=100000 out=runs/rl-state
#   blockrl-train encoder=blockslot encoder.checkpoint=runs/enc/checkpoint.pt policy=bt out=runs/rl
defaults:
  - common
  - scale: tiny
  - env: franka_push
  - encoder: state
  - policy: bt
  - _self_
  - experiment: null         # a paper row preset (conf/experiment/*.yaml), e.g. experiment=ours_bt

frames: ${scale.rl.frames}   # env steps to train for (a list: per object count 1/2/3)
resume: false                # continue out/checkpoint.pt exactly
init_from: null              # a blockrl-train run (or its checkpoint.pt) to start the networks and normaliser from
                             # (e.g. a 1-object policy for 2 objects); ignored when resuming
init_normalizer: all         # init_from: all (carry every normaliser statistic) | varied (only those of the features
                             # that varied in the source; the constant ones, e.g. a never-seen object's tag, restart) | none
progress: true
device: cpu                  # auto | cpu | cuda: where the frozen encoder, the replay and the updates run (envs: CPU)
threads: 1                   # torch intra-op threads (null: torch default); small nets + a shared CPU run best on 1

rl:
  # --- sizes (scale=...) ---
  num_envs: ${scale.rl.num_envs}           # parallel envs = episodes per training loop (Table 6: 16)
  batch_size: ${scale.rl.batch_size}       # Table 6: 512
  buffer_size: ${scale.rl.buffer_size}     # transitions (ECRL: 100k/100k/200k)
  warmup_episodes: ${scale.rl.warmup_episodes}  # uniform random actions before learning (ECRL: 64)
  eval_every: ${scale.rl.eval_every}       # env steps between evaluations (0: only at the end)
  eval_episodes: ${scale.rl.eval_episodes}
  eval_envs: ${scale.rl.eval_envs}
  checkpoint_every: ${scale.rl.checkpoint_every}
  stop_success: null           # stop once an evaluation's success rate reaches this (null: never)
  max_minutes: null            # wall-clock budget of the whole run, resumes included; stops with a checkpoint (null: none)
  # --- algorithm (paper Table 6 / ECRL) ---
  parallel: false              # ParallelEnv instead of SerialEnv (measured: no gain on 2 CPU cores)
  eval_horizon: null           # null: the training horizon (env.horizon, which the env owns)
  lr: 5.0e-4                   # resume=true applies a changed value (and rl.lr_drop's, once it has dropped)
  lr_drop:                     # not in the paper: a late learning-rate drop that keeps what the climb found (docs/rl-defaults.md)
    at_success: ${scale.rl.lr_drop_at_success}  # the first evaluation at or above this success rate lowers lr to
                               # lr_drop.lr for good (null: never; scale=small: 0.85); resuming a run whose best
                               # evaluation already reached it drops at once
    lr: 1.0e-4
  fused_adam: true             # torch's fused Adam kernel (faster for many small tensors; false: foreach)
  compile: false               # torch.compile the actor and critic networks (nn.Module.compile): fewer, fused
                               # kernels per update (benchmarks/rl_throughput.py --compile); compiling takes 1-3
                               # minutes at the start of every process and needs a C++ compiler on CPU
  gamma: 0.98
  tau: 0.05
  target_update: step          # step: polyak after every actor step; iteration: once per collection round (ECRL)
  action_noise: 0.2            # Gaussian exploration noise sigma
  epsilon: 0.3                 # epsilon-greedy: probability of a uniform random action
  decay:                       # ECRL: both decay linearly to final_fraction between these epochs
    final_fraction: 0.5
    epoch_episodes: ${scale.rl.epoch_episodes}
    start_epochs: null         # null: 10 * num_objects
    end_epochs: null           # null: 10 * (num_objects + 1)
  normalize_slots: ${scale.rl.normalize_slots}  # running mean/std (clipped to +-5) of slot features (ECRL's code)
  her_ratio: ${scale.rl.her_ratio}            # fraction of relabelled goals per batch
  moved_fraction: ${scale.rl.moved_fraction}    # share of every batch from episodes that moved an object > 2 cm
  shuffle_tags: false          # not in the paper: permute the objects' index tags in every replay sample (the same
                               # permutation in state, next state and goal; needs encoder=state identity=index), so
                               # every tag learns every object's role (blockrl/replay/augment.py, docs/rl-defaults.md)
  her_goal_source: null        # null: "encoder" for encoder=state, "future_slots" (the future step's slots) for images
  her_objects: joint           # joint (ECRL, the paper): one future step for all objects; independent: each object's
                               # goal relabelled on its own (needs her_goal_source=encoder, i.e. encoder=state)
  reward_objects: null         # null: Eq. 11 over every object; N: the training reward averages the first N objects'
                               # distances only (a probe with env.moving_order=first; success counts every object)
  her_relabel_objects: null    # null: HER relabels every object's goal; N: only the first N objects' (the rest keep
                               # the episode's goal; a probe with env.moving_order=first; needs encoder=state)
  n_step: 1                    # not in the paper (1): n-step returns, the relabelled rewards of n steps summed and
                               # the bootstrap discounted by gamma^n (blockrl/replay/her.py)
  curriculum:                  # not in the paper: objects that move per training episode, stage by stage
    moving_objects: null       # null: off; e.g. [1, 2]: one mover (the other object's goal is its start) until the
                               # training success over the last `window` episodes reaches advance_at, then both
                               # (blockrl/rl/curriculum.py; evaluation always runs the configured task)
    advance_at: 0.5
    window: 40                 # training episodes
    max_stage_frames: null     # advance after this many frames in a stage whatever the success (null: never)
  utd_ratio: 0.5               # gradient steps per env transition
  policy_delay: 2
  target_noise: 0.2
  target_noise_clip: 0.5
  action_l2: 1.0               # actor loss += action_l2 * mean(action^2)
  reward_scale: 5.12           # training reward = reward_scale * Eq. 11; ECRL: 2 / 0.39 m (table half-diagonal)
  target_value_range: [-100.0, 0.0]  # clamp of TD targets (null: none); ECRL: reward range [-2, 0] / (1 - gamma)
  loss_function: l2
  demo_episodes: 0             # >0: ScriptedPusher episodes in the replay before learning (not in the paper;
                               #     counted as frames). Against push's exploration problem; see docs/rl-defaults.md.
  demo_noise: 0.2              # Gaussian noise sigma on the demonstrations' actions
  demo_fraction: 0.125         # share of every batch drawn from the demonstrations (Nair et al. 2018: 128/1024)
  bc_weight: 0.0               # >0: actor loss += bc_weight * Q-filtered behaviour cloning on demonstration rows
  bc_q_filter: true            # clone only where the critic prefers the demonstrated action (false: everywhere)
  views: null                  # image encoders: view indices fed to the encoder (null: all env cameras)
