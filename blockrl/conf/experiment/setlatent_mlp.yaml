# @package _global_
# Paper Table 9 non-object-centric baseline (there: VAE w/ MLP): unstructured set latents + MLP policy, 2 objects.
#   blockrl-train experiment=setlatent_mlp encoder.checkpoint=runs/setlatent/checkpoint.pt scale=paper out=runs/nonoc-mlp
defaults:
  - override /encoder: setlatent
  - override /policy: mlp
env:
  num_objects: 2
