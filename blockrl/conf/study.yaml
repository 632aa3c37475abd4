# blockrl-study out=study
# The CPU-scale study of the paper's Table 2 rows, as blockrl-quickstart is the chain at scale=tiny: franka3d at
# ${scale} -> the block-slot and OSRT encoders on the scale's recipe (dataset recipes: conf/scale/cpu.yaml) ->
# analysis of each (BT's position blocks) -> RL from pixels for every row and seed, beside the state-oracle row ->
# the evaluation grid per row (mean +- std over seeds) -> the report with learning curves. Each stage is a normal
# blockrl command whose folder lands in ${out}/<stage>; rerun the same command after an interruption and finished
# stages are skipped, interrupted ones resume (as the quickstart). README "The CPU-scale study" says how long
# each stage takes on 2 cores.
defaults:
  - common
  - _self_
scale: cpu
dataset: franka3d
num_objects: 1                # 1, or 2 (the paper's task)
frames: 200000                # env steps per RL run
seeds: [0, 1]                 # one RL run per row and seed (the encoders are pretrained once, on seed ${seed})
rows: [ours_bt, ours_eit, osrt_eit, state_bt]  # conf/experiment presets; each pretrains the encoder it names
pretrain_steps:               # per encoder (block-slot found objects on franka3d by 6000 steps at scale=cpu)
  blockslot: 6000
  osrt: 6000
eval_episodes: 64             # goals per evaluation seed and grid cell
eval_seeds: 1
wandb: false
stage_overrides:              # extra overrides per stage kind, e.g. stage_overrides.train='[rl.max_minutes=170]'
  generate: []
  pretrain: []
  analyze: []
  train: []
  eval: []
