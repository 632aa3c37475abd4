# blockrl-report runs='[runs/enc,runs/rl]' out=report
# Gathers each run's metrics.json, config and figures into one markdown report plus a combined metrics.json.
defaults:
  - common
  - _self_
runs: ???
copy_figures: true
wandb: false
