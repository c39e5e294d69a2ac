# @package _global_
# RIG on manipulator bring_ball, the pushing analogue of Visual Pusher.
defaults:
  - override /env: dmc_pusher_goals
  - override /algo: rig

total_frames: 20000  # env frames in all
eval_every: 5000  # frames between evaluations
checkpoint_every: 5000  # frames between checkpoints
buffer:
  size: 100000  # transitions kept
eval_max_steps: 100  # steps per evaluation episode (the episode length)
collector:
  frames_per_batch: 100  # one episode per batch
algo:
  success_threshold: 0.1  # ball within 10 cm of its goal
