# @package _global_
# RIG on Visual Reacher: imagined goals, latent-distance reward, prior + future relabeling.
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
