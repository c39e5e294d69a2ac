# @package _global_
# The reflexive behaviour alone: avoid the keeper (-1 per collision, gamma 0.1) on keeper states.
defaults:
  - override /env: soccer_keeper_wide
  - override /algo: qlearn

total_frames: 3000  # actions in all
eval_every: 3000  # actions between evaluations
eval_episodes: 20  # trials per evaluation
eval_max_steps: 500  # action cap of one evaluation trial
checkpoint_every: 3000  # actions between checkpoints
env:
  reward_mode: avoid  # -1.0 on each collision with the keeper
collector:
  frames_per_batch: 10  # actions per collected batch
logger:
  log_every: 500  # actions between log rows
  video: false  # rendering-free: no frames to film
algo:
  design: wide_near  # the keeper recipes' design: on the wide lens, keeper bins in degrees
  gamma: 0.1  # a reflex looks one or two actions ahead (the paper's gamma_r)
