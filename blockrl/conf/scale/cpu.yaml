# scale=cpu: scale=small plus the pretraining recipe that found objects on 2 CPU cores (docs/object-discovery.md):
# 32x32 datasets, batch 32 x 256 rays, the mixture decoder and the table-plane ray code, and for block-slot the
# balanced mask loss from step 2000. Policies, RL and the encoder's widths are scale=small's.
defaults:
  - small
  - _self_
name: cpu
dataset:
  image_size: 32
encoder:
  ray_encoding: {plane_octaves: 6, plane_start: -1}
  decoder: {kind: mixture}
  mask_loss: balanced  # Eq. 4's error averaged over role and other rays apart: the plain mean let the background take
                       # every ray (docs/object-discovery.md)
pretrain:
  mask_start: 2000     # block-slot: mask losses join once the object slots have formed (measured on clevr3d: ~2000)
  batch_size: 32
  rays_per_scene: 256
  dataset_recipes:     # blockrl-pretrain merges the one of its data's dataset (command-line keys win)
    franka3d:          # objects are 2% of a view (6 pixels at 32x32): a quarter of the target rays from object
                       # pixels, block-slot's mask losses at 0.1 (docs/object-discovery.md); clevr3d needs none
      loader: {object_ray_fraction: 0.25}
      encoder: {lambda_bg: 0.1, lambda_agent: 0.1}
  eval_every: 500
