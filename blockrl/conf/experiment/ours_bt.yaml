# @package _global_
# Paper Tables 2, 3, 8 "Ours w/ BT": frozen 3D block-slot encoder + Block Transformer, 2-object push, Table 6 RL
# hyperparameters at scale=paper. Needs a pretrained checkpoint and its blockrl-analyze output (the position blocks,
# in runs/enc/analysis/layout.json):
#   blockrl-analyze checkpoint=runs/enc/checkpoint.pt data=data/franka3d out=runs/enc/analysis
#   blockrl-train experiment=ours_bt encoder.checkpoint=runs/enc/checkpoint.pt encoder.layout=runs/enc/analysis \
#     scale=paper seed=0 out=runs/ours-bt-s0
#   blockrl-eval run='[runs/ours-bt-s0,runs/ours-bt-s1,runs/ours-bt-s2]' episodes=400 seeds=1 out=runs/ours-bt/eval
# Table 13 (low vs high DCI) and Table 15 (suboptimal masks) are this preset with another encoder checkpoint.
defaults:
  - override /encoder: blockslot
  - override /policy: bt
env:
  num_objects: 2
