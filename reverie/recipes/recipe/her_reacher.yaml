# @package _global_
# HER baseline on Visual Reacher: latent reward, future relabeling only.
defaults:
  - override /env: dmc_reacher_goals
  - override /algo: rig

total_frames: 20000  # env frames in all
eval_every: 5000  # frames between evaluations
eval_max_steps: 50  # steps per evaluation episode (the episode length)
checkpoint_every: 5000  # frames between checkpoints
buffer:
  size: 100000  # transitions kept
collector:
  frames_per_batch: 50  # one episode per batch
algo:
  relabel: [0.0, 1.0, 0.0, 0.0]  # rollout, future, prior, buffer
