# @package _global_
# Shoot past the keeper, switching to Q_k whenever the keeper looks large in the image.
defaults:
  - override /env: soccer_keeper_wide
  - override /algo: qlearn

total_frames: 18000  # actions in all: Q_g, then Q_k, then the coordinated stage
eval_every: 9000  # actions between evaluations (Q_g alone until the coordination starts)
eval_episodes: 50  # trials per evaluation
eval_max_steps: 500  # action cap of one evaluation trial
checkpoint_every: 9000  # actions between checkpoints
collector:
  frames_per_batch: 10  # actions per collected batch
logger:
  log_every: 1000  # actions between log rows
  video: false  # rendering-free: no frames to film
algo:
  design: wide_near  # the ball-goal bins of the wide lens with near-ball sizes (ceiling 90-92 %)
  coordination: switch  # how Q_g and Q_k are combined
  goal_frames: 15000  # actions to learn Q_g (shooting, no keeper, gamma 0.8)
  keeper_frames: 3000  # actions to learn Q_k (avoiding, gamma 0.1)
  lem: true  # easy missions for the shooting stages
