# scale=cpu: scale=small plus the pretraining recipe that found objects on 2 CPU cores (README, "Object discovery"):
# 32x32 datasets, batch 32 x 256 rays, the mixture decoder and the table-plane ray code. Policies, RL and the
# encoder's widths are scale=small's.
defaults:
  - small
  - _self_
name: cpu
dataset:
  image_size: 32
encoder:
  ray_encoding: {plane_octaves: 6, plane_start: -1}
  decoder: {kind: mixture}
pretrain:
  batch_size: 32
  rays_per_scene: 256
  eval_every: 500
