# scale=paper: sizes of every part at this scale; sections are read by each part's config via ${scale.<part>...}
name: paper
policy:  # blockrl.policies (conf/policy/*.yaml): ECRL / paper sizes
  embed_dim: 64
  num_heads: 8
  mlp_hidden: 256
  head_layers: 3
  flat_mlp_hidden: 256  # policy=mlp's width (ECRL's MLP baseline: 256)
dataset:  # blockrl.data (conf/dataset/*.yaml): the paper's App. A.2 sizes
  image_size: 128
  chunk_size: 256
  franka3d: {num_train: 30000, num_test: 200, num_views: 6}
  clevr3d: {num_train: 20000, num_test: 1000, num_views: 6}
analyze:  # blockrl-analyze (conf/analyze.yaml)
  num_scenes: 350
  dci_estimators: 100
  kmeans_k: 10
rl:  # blockrl-train / blockrl-eval: paper Table 6 + ECRL (16 envs = 16 episodes per training loop, batch 512)
  num_envs: 16
  frames: [480000, 3000000, 6000000]   # ECRL totalTimesteps for 1/2/3 objects
  batch_size: 512
  buffer_size: [100000, 100000, 200000]
  warmup_episodes: 64
  epoch_episodes: 800
  eval_every: 24000
  eval_episodes: 96
  eval_envs: 16
  checkpoint_every: 24000
  eval_goals: 400        # paper: 400 goals per seed, 3 seeds
  eval_seeds: 3
  # Learning settings: the paper's Table 6 where it gives a value, ECRL's code where it is silent.
  her_ratio: 0.3         # Table 6 (ECRL's code relabels 0.8; scale=small follows the code)
  normalize_slots: true  # ECRL's code (the paper runs ECRL's TD3 + HER; Table 6 does not mention it)
  moved_fraction: 0.0    # not in the paper: uniform replay sampling
  lr_drop_at_success: null  # Table 6: one constant learning rate
encoder:  # blockrl.encoders (conf/encoder/*.yaml): paper Table 4 (IsaacGym3D) on OSRT's encoder
  num_slots: 5           # bg + agent + 3 objects (Table 4 lists 4; clevr3d: num_slots=4 num_agent_slots=0)
  slot_dim: 64
  num_blocks: 8          # block size 8
  num_prototypes: 16     # Clevr3D: 20
  slot_iters: 3
  slot_mlp_hidden: 512
  lambda_mask: 0.5
  mask_loss: paper     # Eq. 4 as written (mean over rays); scale=cpu: balanced
  ray_encoding: {origin_octaves: 8, origin_start: -2, dir_octaves: 8, dir_start: 0, plane_octaves: 0}
  srt: {conv_blocks: [[96, 192], [192, 384], [384, 768]], out_dim: 768, depth: 5, heads: 12, dim_head: 64, mlp_dim: 1536}
  decoder: {kind: slot_mixer, depth: 2, heads: 12, dim_head: 5, mlp_dim: 128, mix_dim: 64, render_hidden: 1536, render_layers: 4}
pretrain:  # blockrl-pretrain (conf/pretrain.yaml): Table 4
  steps: 1500000
  batch_size: 40
  num_input_views: 3
  rays_per_scene: 4096
  lr: 1.0e-4
  warmup_steps: 2500
  eval_every: 10000
  eval_scenes: 200
  mask_start: 0        # mask losses from this step on (scale=cpu: 2000)
  dataset_recipes: {}  # per dataset name: config values this scale needs for it (scale=cpu: franka3d's)
  ckpt_every: 5000
