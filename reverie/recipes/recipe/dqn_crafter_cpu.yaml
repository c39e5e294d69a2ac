# @package _global_
# DQN on Crafter sized for a 2-core CPU: the default of `make train`, under 10 minutes.
defaults:
  - override /env: crafter
  - override /algo: dqn

total_frames: 100000  # env frames in all
eval_every: 25000  # frames between evaluations
eval_episodes: 4  # episodes per evaluation
eval_max_steps: 500  # steps per evaluation episode
checkpoint_every: 25000  # frames between checkpoints
env:
  length: 1000  # shorter episodes than Crafter's 10000
buffer:
  size: 100000  # transitions kept
algo:
  init_random_frames: 2000  # random frames before learning
  eps_frames: 50000  # epsilon annealing
  depth: 16  # a small conv encoder
  hidden: 128  # a small Q head
  updates_per_batch: 2  # gradient steps per 100 frames
