# blockrl-analyze checkpoint=runs/enc/checkpoint.pt data=data/franka3d-tiny out=runs/enc/analysis
# Metrics (PSNR, FG-ARI, DCI; multi- vs single-view, Table 7) and figures (Fig. 3, 7, 9, 10) of a scene model;
# writes the layout it finds (position blocks, block-slot models) to ${out}/layout.json, never into the checkpoint:
#   blockrl-train encoder=blockslot encoder.checkpoint=runs/enc/checkpoint.pt encoder.layout=runs/enc/analysis ...
defaults:
  - common
  - scale: tiny
  - _self_
checkpoint: ???
data: ???
part: test
num_scenes: ${scale.analyze.num_scenes}  # the first N scenes of the part; null = all
batch_size: 4
num_input_views: 3   # multi-view setting: views 0..n-1 are inputs; every other view is novel (rendered, scored)
single_view: 0       # single-view setting (Table 7): this input view alone, same novel views
match_slots: auto    # auto | objects (layout.objects) | all; auto = objects for models with slot roles, all for OSRT
fg_ignore_ids: [0]   # ground-truth ids left out of FG-ARI (0 = background; the agent counts as a segment)
device: cpu          # cpu | cuda | auto
threads: null        # torch threads (null: torch default), as blockrl-pretrain/train/eval
dci:
  n_estimators: ${scale.analyze.dci_estimators}
  max_depth: 3
  num_bins: 10        # x, y are binned into this many equal-count classes
  train_frac: 0.75
  num_blocks: 8       # pseudo-blocks for layouts without blocks (OSRT)
  position_threshold: 0.5
  seed: ${seed}
kmeans:
  k: ${scale.analyze.kmeans_k}
  examples: 8
  crop: 32
figures:
  scenes: 2
  views: 3
curves: [recon, mask_bg, mask_agent, psnr, eval_psnr, eval_fg_ari, eval_obj_fg_ari, eval_obj_pixels_in_object_slots]  # pretrain.csv columns drawn (Fig. 11; when objects appear)
