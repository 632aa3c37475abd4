# blockrl-render env.split=cg out=renders/cg
# Renders sampled episodes of env=franka_push: every view of the start state and of its goal, each with its
# segmentation beside, to out/render.png (one PNG per episode), plus out/metrics.json (factors, positions, cameras).
defaults:
  - common
  - scale: tiny
  - env: franka_push
  - _self_
episodes: 1        # episodes to sample (render.png, render_1.png, ...)
scale_up: 2        # nearest-neighbour upscaling of the PNG cells
wandb: false
