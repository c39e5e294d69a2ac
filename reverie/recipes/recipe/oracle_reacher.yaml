# @package _global_
# Oracle on Reacher: state-based TD3 on the true state and goal, true-distance reward.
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
  reward: state  # true states, true distance
  relabel: [0.5, 0.5, 0.0, 0.0]  # rollout and future goals (no prior on true states)
