# blockrl-quickstart out=quickstart
# The whole chain at scale=tiny: dataset -> encoder pretraining -> analysis -> RL (oracle state and frozen
# block-slot encoder) -> evaluation grid -> report. The state RL stage runs beside the image chain (the second
# core), at its own scale and policy, long enough to learn (1-object push: the MLP passes 0.4 success by 30k
# frames at scale=small, on one core). Each stage is a normal blockrl command whose folder lands in
# ${out}/<stage>. Rerun the same command after an interruption: a finished stage (its metrics.json) is skipped, an
# interrupted train/pretrain stage continues its checkpoint.pt (resume=true), a stage that left only start-up files
# starts again (overwrite=true), the dataset resumes itself; the report is rebuilt every time (overwrite=true).
defaults:
  - common
  - _self_
scale: tiny
dataset: franka3d
encoder: blockslot
policy: bt
pretrain_steps: 1000
state_policy: mlp             # the state RL stage: the policy that learns 1-object push fastest per minute
state_scale: small            # ... at the sizes it learns at
state_frames: 30000
state_eval_every: 5000        # evaluations along the way (the report draws the curve)
state_eval_episodes: 32       # goals of the state run's evaluation grid (the image run's: eval_episodes)
image_frames: 400
eval_episodes: 4
eval_seeds: 1
wandb: false
# extra overrides per stage, e.g. quickstart stage_overrides.pretrain='[pretrain.batch_size=4]'
stage_overrides:
  generate: []
  pretrain: []
  analyze: []
  train_state: []
  train_image: []
  eval_state: []
  eval_image: []
