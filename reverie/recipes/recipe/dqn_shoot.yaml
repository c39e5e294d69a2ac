# @package _global_
# DQN from the 64x48 camera image on the shooting task, with torchrl's DQNLoss: the deep baseline.
defaults:
  - override /env: soccer_shoot_pixels
  - override /algo: dqn

total_frames: 100000  # primitive steps in all
eval_every: 25000  # frames between evaluations
eval_episodes: 10  # trials per evaluation
eval_max_steps: 500  # the env's trial length
checkpoint_every: 25000  # frames between checkpoints
env:
  mission: 0.5  # starts half-way between the easy mission and arbitrary ones
buffer:
  size: 100000  # transitions kept
algo:
  gamma: 0.97  # per primitive step: about gamma 0.8 over an action of eight primitives
  init_random_frames: 2000  # random frames before learning
  eps_frames: 50000  # epsilon annealing
  depth: 16  # a small conv encoder
  hidden: 128  # a small Q head
  updates_per_batch: 2  # gradient steps per 100 frames
