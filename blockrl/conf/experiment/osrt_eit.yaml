# @package _global_
# Paper Tables 2, 8 "OSRT w/ EIT": frozen OSRT slots (vanilla slot attention) + EIT, 2 objects.
#   blockrl-train experiment=osrt_eit encoder.checkpoint=runs/osrt/checkpoint.pt scale=paper out=runs/osrt-eit
defaults:
  - override /encoder: osrt
  - override /policy: eit
env:
  num_objects: 2
