# @package _global_
# DreamerV3 on the Wood task's reward (+1 per wood collected), the reward-trained reference for Dreamer + AIL on Wood.
defaults:
  - override /env: crafter
  - override /algo: dreamer

env:
  num_envs: 4  # Crafter worlds stepped as one batch: the policy acts on 4 frames at once
  length: 500  # episode cap (the Wood demonstrations' length)
  size: 32  # frames of 32x32 pixels: a CPU budget (DreamerV3: 64)
  reward: collect_wood  # +1 each time wood is collected; crafter's reward pays the first one only
algo:
  reward: env  # the model's reward head, trained on the env's (the task's) reward
  task: wood  # metrics: the share of episodes that collect wood, wood per episode
  size: tiny  # a CPU world model (DreamerV3 on Crafter: XL, on a GPU)
  batch_size: 8  # chunks per update
  batch_length: 32  # steps per chunk
  imagine_starts: 64  # posterior states imagination starts from
  reward_share: 0.5  # half of each batch's chunks hold a wood row: at 0.23% of uniform replay, the reward head fits 1% of the gap (BENCHMARKS)
collector:
  frames_per_batch: 8  # env steps between updates: replay ratio 8 x 32 / 8 = 32
total_frames: 100000  # env steps
eval_every: 20000  # frames between evaluations
eval_episodes: 16  # evaluation episodes (sampled, and again greedy)
eval_max_steps: 500  # steps per evaluation episode
checkpoint_every: 10000  # frames between checkpoints
buffer:
  size: 1000000  # replay capacity (frames on disk, memory-mapped)
