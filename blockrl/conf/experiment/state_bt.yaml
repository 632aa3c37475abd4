# @package _global_
# Oracle-state Block Transformer on 1-object push (the learning benchmark's row):
#   blockrl-train experiment=state_bt scale=small out=runs/state-bt
defaults:
  - override /encoder: state
  - override /policy: bt
env:
  num_objects: 1
