# @package _global_
# Settings every entry point shares. `out` is required: the folder the command writes to.
out: ???
seed: 0
wandb: true  # offline by default (WANDB_MODE=offline); set wandb=false to disable
hydra:
  run:
    dir: ${out}
  sweep:  # --multirun: give each job its own out, e.g. out='runs/sweep/${hydra:job.num}'
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  output_subdir: .hydra
  job:
    chdir: false
