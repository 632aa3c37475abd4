# @package _global_
# Settings every entry point shares. `out` is required: the folder the command writes to.
out: ???
seed: 0
wandb: true  # offline by default (WANDB_MODE=offline); set wandb=false to disable
hydra:
  run:
    dir: ${out}
  sweep:
    dir: ${out}
    subdir: ${hydra.job.num}
  output_subdir: .hydra
  job:
    chdir: false
