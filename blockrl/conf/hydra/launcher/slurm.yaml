# Sweeps on a Slurm cluster: `pip install -e ".[slurm]"` then `--multirun hydra/launcher=slurm seed=0,1,2`.
defaults:
  - submitit_slurm
timeout_min: 720
gpus_per_node: 1
tasks_per_node: 1
cpus_per_task: 8
mem_gb: 64
