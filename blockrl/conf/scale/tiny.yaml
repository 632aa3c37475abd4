# scale=tiny: sizes of every part at this scale; sections are read by each part's config via ${scale.<part>...}
name: tiny
policy:  # blockrl.policies (conf/policy/*.yaml)
  embed_dim: 32
  num_heads: 4
  mlp_hidden: 64
  head_layers: 2
  flat_mlp_hidden: 64  # policy=mlp's width
dataset:  # blockrl.data (conf/dataset/*.yaml): scenes per part, image size, views per scene
  image_size: 64
  chunk_size: 16
  franka3d: {num_train: 24, num_test: 8, num_views: 6}
  clevr3d: {num_train: 24, num_test: 8, num_views: 6}
analyze:  # blockrl-analyze (conf/analyze.yaml)
  num_scenes: 16
  dci_estimators: 20
  kmeans_k: 4
rl:  # blockrl-train / blockrl-eval (conf/train.yaml, conf/eval.yaml): sizes; algorithm constants live in train.yaml
  num_envs: 2
  frames: 240            # env steps (per object count when a list)
  batch_size: 32
  buffer_size: 20000
  warmup_episodes: 2
  epoch_episodes: 4      # ECRL's exploration decay runs from 10K to 10(K+1) epochs of this many episodes
  eval_every: 240
  eval_episodes: 4
  eval_envs: 2
  checkpoint_every: 240
  eval_goals: 4          # blockrl-eval: goals per seed
  eval_seeds: 1
  # learning settings, as scale=small (see there)
  her_ratio: 0.8
  normalize_slots: true
  moved_fraction: 0.5
  lr_drop_at_success: null
encoder:  # blockrl.encoders (conf/encoder/*.yaml): SceneModel sizes
  num_slots: 5
  slot_dim: 32
  num_blocks: 4
  num_prototypes: 8
  slot_iters: 2
  slot_mlp_hidden: 64
  lambda_mask: 0.5
  mask_loss: paper     # Eq. 4 as written (mean over rays); scale=cpu: balanced
  ray_encoding: {origin_octaves: 4, origin_start: -1, dir_octaves: 6, dir_start: 0, plane_octaves: 0}
  srt: {conv_blocks: [[16, 32], [32, 64]], out_dim: 64, depth: 1, heads: 2, dim_head: 32, mlp_dim: 128}
  decoder: {kind: slot_mixer, depth: 1, heads: 2, dim_head: 16, mlp_dim: 64, mix_dim: 32, render_hidden: 64, render_layers: 2}
pretrain:  # blockrl-pretrain (conf/pretrain.yaml)
  steps: 300
  batch_size: 4
  num_input_views: 3
  rays_per_scene: 256
  lr: 1.0e-3
  warmup_steps: 20
  eval_every: 100
  eval_scenes: 8
  mask_start: 0        # mask losses from this step on (scale=cpu: 2000)
  dataset_recipes: {}  # per dataset name: config values this scale needs for it (scale=cpu: franka3d's)
  ckpt_every: 100
