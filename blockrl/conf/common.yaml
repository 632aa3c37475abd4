# @package _global_
# Settings every entry point shares. `out` is required: the folder the command writes to.
out: ???
seed: 0
wandb: true      # offline by default (WANDB_MODE=offline); set wandb=false to disable
overwrite: false # true: replace the run of this tool that out= holds (its folder is emptied first)
debug: false     # true: a user error (bad value, missing file) shows its traceback instead of one line
hydra:
  run:
    dir: ${out}
  sweep:  # --multirun: give each job its own out, e.g. out='runs/sweep/${hydra:job.num}'
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  output_subdir: .hydra
  job:
    chdir: false
  job_logging:  # library INFO lines (absl, matplotlib) go to out/<tool>.log only; the console shows warnings
    handlers:
      console:
        level: WARNING
        stream: ext://sys.stderr
