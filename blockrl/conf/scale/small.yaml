# scale=small: sizes of every part at this scale; sections are read by each part's config via ${scale.<part>...}
name: small
policy:  # blockrl.policies (conf/policy/*.yaml)
  embed_dim: 64
  num_heads: 4
  mlp_hidden: 128
  head_layers: 3
  flat_mlp_hidden: 256  # policy=mlp's width; 128 plateaued near 0.86 success on 1-object push
                        # (docs/rl-defaults.md)
dataset:  # blockrl.data (conf/dataset/*.yaml): scenes per part, image size, views per scene
  image_size: 64
  chunk_size: 64
  franka3d: {num_train: 3000, num_test: 100, num_views: 6}
  clevr3d: {num_train: 3000, num_test: 200, num_views: 6}
analyze:  # blockrl-analyze (conf/analyze.yaml)
  num_scenes: 200
  dci_estimators: 50
  kmeans_k: 10
rl:  # blockrl-train / blockrl-eval (conf/train.yaml, conf/eval.yaml): sizes; algorithm constants live in train.yaml
  num_envs: 8
  frames: [200000, 600000, 1200000]   # 1 object, tip at 2 cm: MLP 0.89 at 40k, EIT 0.92 at 100k, BT 0.92 at 165k
  batch_size: 256
  buffer_size: 100000
  warmup_episodes: 16
  epoch_episodes: 40
  eval_every: 10000
  eval_episodes: 64
  eval_envs: 8
  checkpoint_every: 10000
  eval_goals: 96
  eval_seeds: 3
  # Learning settings. The paper (Table 6) and ECRL's code disagree on the HER ratio; this scale follows what was
  # measured to learn on 1-object push within its frames (docs/rl-defaults.md):
  her_ratio: 0.8         # ECRL's code (n_sampled_goal=4); the paper's Table 6 says 0.3
  normalize_slots: true  # ECRL's code normalises entity features (running mean/std, clip 5); the paper is silent
  moved_fraction: 0.5    # not in the paper nor ECRL: half of every batch from episodes that moved an object
  lr_drop_at_success: 0.85  # not in the paper nor ECRL (constant lr): 5e-4 -> 1e-4 once an eval reaches 0.85
                           # (the 1-object MLP sat at 0.83-0.89 for 90k frames under a 0.9 trigger;
                           # docs/rl-defaults.md)
encoder:  # blockrl.encoders (conf/encoder/*.yaml): SceneModel sizes
  num_slots: 5
  slot_dim: 64
  num_blocks: 8
  num_prototypes: 16
  slot_iters: 3
  slot_mlp_hidden: 256
  lambda_mask: 0.5
  mask_loss: paper     # Eq. 4 as written (mean over rays); scale=cpu: balanced
  ray_encoding: {origin_octaves: 8, origin_start: -2, dir_octaves: 8, dir_start: 0, plane_octaves: 0}
  srt: {conv_blocks: [[32, 64], [64, 128], [128, 256]], out_dim: 256, depth: 3, heads: 4, dim_head: 64, mlp_dim: 512}
  # decoder kind: slot_mixer (OSRT, the paper) | mixture (per-slot renders composited by softmax alpha)
  decoder: {kind: slot_mixer, depth: 2, heads: 4, dim_head: 16, mlp_dim: 128, mix_dim: 64, render_hidden: 128, render_layers: 3}
pretrain:  # blockrl-pretrain (conf/pretrain.yaml)
  steps: 20000
  batch_size: 8
  num_input_views: 3
  rays_per_scene: 1024
  lr: 4.0e-4
  warmup_steps: 500
  eval_every: 1000
  eval_scenes: 32
  mask_start: 0        # mask losses from this step on (scale=cpu: 2000)
  dataset_recipes: {}  # per dataset name: config values this scale needs for it (scale=cpu: franka3d's)
  ckpt_every: 500
