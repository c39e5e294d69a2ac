# @package _global_
# DQN on Crafter pixels: the first Q-learning variant, at a full budget.
defaults:
  - override /env: crafter
  - override /algo: dqn

total_frames: 1000000  # env frames in all
eval_every: 50000  # frames between evaluations
eval_episodes: 10  # episodes per evaluation
eval_max_steps: 10000  # the full Crafter episode
checkpoint_every: 50000  # frames between checkpoints
buffer:
  size: 500000  # transitions kept
algo:
  init_random_frames: 10000  # random frames before learning
  eps_frames: 200000  # epsilon annealing
collector:
  workers: 2  # env processes
