# @package _global_
# Tabular Q-learning to shoot from arbitrary starts on the hand-designed ball-goal states.
defaults:
  - override /env: soccer_shoot_wide
  - override /algo: qlearn

total_frames: 15000  # actions (each a run of one primitive until the state changes)
eval_every: 3750  # actions between evaluations
eval_episodes: 50  # trials per evaluation
eval_max_steps: 500  # action cap of one evaluation trial (the env truncates at 500 primitives)
checkpoint_every: 3750  # actions between checkpoints
collector:
  frames_per_batch: 10  # actions per collected batch (one tabular update each)
logger:
  log_every: 750  # actions between log rows
  video: false  # rendering-free: no frames to film
algo:
  design: wide_near  # the ball-goal bins of the wide lens with near-ball sizes (ceiling 90-92 %)
