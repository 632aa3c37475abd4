# @package _global_
# Oracle-state EIT on 1-object push (the learning benchmark's baseline row):
#   blockrl-train experiment=state_eit scale=small out=runs/state-eit
defaults:
  - override /encoder: state
  - override /policy: eit
env:
  num_objects: 1
