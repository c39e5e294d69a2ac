# @package _global_
# Tabular shooting with Learning from Easy Missions: the start moves from the goal mouth outwards.
defaults:
  - override /env: soccer_shoot_wide
  - override /algo: qlearn

total_frames: 15000  # actions in all
eval_every: 3750  # actions between evaluations (always from arbitrary starts)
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
  lem: true  # start easy, harder as the success rate rises
  lem_step: 0.1  # mission levels 0, 0.1, ..., 1: a jump of 0.25 stalls the learner
  lem_window: 20  # trials per success-rate window
  lem_threshold: 0.3  # training success rate (with exploration) that opens the next level
