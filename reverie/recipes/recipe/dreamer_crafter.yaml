# @package _global_
# DreamerV3 on Crafter's own reward, the reference for Dreamer + AIL.
defaults:
  - override /env: crafter
  - override /algo: dreamer

env:
  num_envs: 4  # Crafter worlds stepped as one batch: the policy acts on 4 frames at once
  length: 10000  # Crafter's default episode cap
algo:
  reward: env  # the model's reward head, trained on the env's reward
  task: survival  # metrics: the Crafter score and the success rates
collector:
  frames_per_batch: 64  # env steps between updates
total_frames: 100000  # env steps
eval_every: 20000  # frames between evaluations
eval_episodes: 4  # evaluation episodes
eval_max_steps: 2000  # steps per evaluation episode
checkpoint_every: 10000  # frames between checkpoints
buffer:
  size: 1000000  # replay capacity (frames on disk, memory-mapped)
