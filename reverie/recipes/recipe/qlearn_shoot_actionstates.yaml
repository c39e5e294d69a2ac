# @package _global_
# Action-based state construction: learn on the grid, merge cells by greedy action, learn again.
defaults:
  - override /env: soccer_shoot_wide
  - override /algo: qlearn

total_frames: 15000  # actions in all, both stages
eval_every: 3750  # actions between evaluations
eval_episodes: 50  # trials per evaluation
eval_max_steps: 500  # action cap of one evaluation trial
checkpoint_every: 3750  # actions between checkpoints
collector:
  frames_per_batch: 10  # actions per collected batch
logger:
  log_every: 750  # actions between log rows
  video: false  # rendering-free: no frames to film
algo:
  design: wide_near  # the ball-goal bins of the wide lens with near-ball sizes (ceiling 90-92 %)
  states: actions  # merge the grid's cells that share a greedy action
  construct_frames: 7500  # actions on the grid before the merge; the rest on the merged states
  lem: true  # easy missions first, in both stages
