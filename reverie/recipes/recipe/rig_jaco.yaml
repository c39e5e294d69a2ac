# @package _global_
# RIG on the Jaco arm reaching a site (dm_control manipulation).
defaults:
  - override /env: jaco_reach_goals
  - override /algo: rig

total_frames: 20000  # env frames in all
eval_every: 5000  # frames between evaluations
eval_max_steps: 50  # steps per evaluation episode (the episode length)
checkpoint_every: 5000  # frames between checkpoints
buffer:
  size: 100000  # transitions kept
collector:
  frames_per_batch: 50  # one episode per batch
env:
  time_limit: 2.0  # seconds: 50 steps, as evaluated (state oracle at 20k: 0.047 m; 0.214 m at 250)
algo:
  success_threshold: 0.05  # hand within 5 cm of the goal site
