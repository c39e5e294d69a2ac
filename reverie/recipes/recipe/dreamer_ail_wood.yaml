# @package _global_
# Dreamer + AIL on Crafter wood: a discriminator on expert vs imagined model states rewards imagination.
defaults:
  - override /env: crafter
  - override /algo: dreamer

env:
  num_envs: 4  # Crafter worlds stepped as one batch: the policy acts on 4 frames at once
  length: 500  # episode cap (the demonstrations' length)
algo:
  reward: ail  # adversarial imitation; the env's reward is never used
  task: wood  # the expert and the metrics
collector:
  frames_per_batch: 64  # env steps between updates
total_frames: 100000  # env steps
eval_every: 20000  # frames between evaluations
eval_episodes: 8  # evaluation episodes
eval_max_steps: 500  # steps per evaluation episode
checkpoint_every: 10000  # frames between checkpoints
buffer:
  size: 1000000  # replay capacity (frames on disk, memory-mapped)
