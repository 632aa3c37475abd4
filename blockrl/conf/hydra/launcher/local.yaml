# Sweeps on this machine: `--multirun hydra/launcher=local seed=0,1,2`. Runs jobs in parallel processes
# with joblib (hydra-joblib-launcher). Keep n_jobs at the core count; each job should use few threads.
defaults:
  - joblib
n_jobs: 2
backend: loky
