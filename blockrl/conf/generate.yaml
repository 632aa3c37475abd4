# blockrl-generate dataset=franka3d|clevr3d scale=tiny out=data/franka3d-tiny
# Writes the dataset into out/ (train/, test/, manifest.json), plus out/metrics.json and out/preview.png.
# Rerunning the same command resumes an interrupted run, or on a finished dataset checks every chunk's checksum and
# regenerates exactly the damaged chunks; another config in the same out/ needs overwrite=true.
defaults:
  - common
  - scale: tiny
  - dataset: franka3d
  - _self_

workers: 1              # worker processes (spawn); scenes are identical for any count
chunk_size: ${scale.dataset.chunk_size}   # scenes per commit and per checksum (a resumed dataset keeps its own)
overwrite: false
max_scenes: null        # stop after this many new scenes (rerun to continue)
preview: true           # out/preview.png: views, segmentation, factors of a few scenes
preview_scenes: 4
progress: true
wandb: false
