# @package _global_
# Paper Tables 2, 8 "Ours w/ EIT": frozen 3D block-slot encoder + ECRL's Entity Interaction Transformer, 2 objects.
#   blockrl-train experiment=ours_eit encoder.checkpoint=runs/enc/checkpoint.pt scale=paper out=runs/ours-eit
defaults:
  - override /encoder: blockslot
  - override /policy: eit
env:
  num_objects: 2
