# blockrl-eval: the grid of paper Tables 2 and 3 for trained policies.
#   blockrl-eval run=runs/rl out=runs/rl/eval
#   blockrl-eval run='[runs/rl-s0,runs/rl-s1,runs/rl-s2]' episodes=400 seeds=1 out=runs/rl/eval
defaults:
  - common
  - scale: tiny
  - _self_

run: ???                     # a blockrl-train output folder, or a list of them (one per training seed)
episodes: ${scale.rl.eval_goals}   # goals per seed (paper: 400)
seeds: ${scale.rl.eval_seeds}      # evaluation seeds per run (mean +- std over runs x seeds)
num_envs: 8                  # envs evaluated side by side
horizon: null                # null: the run's eval horizon (its training horizon unless rl.eval_horizon)
env_settings:                # table column -> env split
  ID: train
  CG: cg
  CG (same color): cg_same_color
  OOD: ood
settings: null               # which env_settings to run, e.g. settings='[ID,OOD]' (null: all)
view_settings: [id_multi, ood_multi, id_single, ood_single]  # image encoders only (a state run has none)
single_view: 0               # the training camera used by id_single (0 = front)
videos: 1                    # rollout videos per (env, view) cell, first seed only (0: none)
video_format: gif            # gif | mp4
progress: true
threads: 1
