# blockrl-pretrain: train a SceneModel on a multi-view dataset (paper Sec. 2.1, App. A.2).
#   blockrl-pretrain encoder=blockslot data=data/franka3d-tiny scale=tiny steps=2000 out=runs/enc
defaults:
  - common
  - scale: tiny
  - encoder: blockslot
  - _self_

data: ???                 # dataset folder written by blockrl-generate, or "synthetic" (analytic scenes, no dataset)
loader:                   # extra blockrl.data.loader.MultiViewDataset options for training (e.g. camera_set, targets_include_inputs)
  object_ray_fraction: 0.0  # share of target rays drawn from object pixels (not in the paper; evaluation stays uniform)
synthetic: {num_train: 16, num_test: 4, num_views: 5, size: 32, num_objects: 2, agent: true}
steps: ${scale.pretrain.steps}
batch_size: ${scale.pretrain.batch_size}
num_input_views: ${scale.pretrain.num_input_views}
rays_per_scene: ${scale.pretrain.rays_per_scene}
optim:
  name: adamw             # adam | adamw
  lr: ${scale.pretrain.lr}
  betas: [0.9, 0.999]
  weight_decay: 0.0
  warmup_steps: ${scale.pretrain.warmup_steps}
  decay: cosine           # cosine | exp (OSRT) | none
  min_lr_ratio: 0.1
  decay_rate: 0.16        # exp: lr * decay_rate ** (step / decay_steps)
  decay_steps: null       # null: steps
  grad_clip: 1.0          # 0 disables
  fused: true             # fused Adam(W) kernel (CPU and CUDA)
eval_every: ${scale.pretrain.eval_every}
eval_scenes: ${scale.pretrain.eval_scenes}
ckpt_every: ${scale.pretrain.ckpt_every}
log_every: 10
render_chunk: 8192
resume: false
dataset_recipes: ${scale.pretrain.dataset_recipes}  # per dataset (its manifest's name): values merged into this config
                          # unless given on the command line (blockrl/encoders/recipes.py)
mask_start: ${scale.pretrain.mask_start}  # mask losses (encoder.lambda_bg/lambda_agent) off before this step (not in the paper: from step 0
                          # they let the background slot take every ray before any object slot is informative)
stop_at: null            # stop (with a checkpoint) after this step: time-boxed jobs, preemption tests
amp: auto                 # auto (bf16 on CUDA and on AMX/AVX512-BF16 CPUs) | bf16 | none
compile: false            # torch.compile the loss (CUDA)
device: auto              # auto | cpu | cuda
threads: null             # torch threads (default: all cores, split between DDP ranks on CPU)
progress: true
