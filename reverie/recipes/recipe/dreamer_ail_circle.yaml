# @package _global_
# Dreamer + AIL on Crafter circle: a discriminator on expert vs imagined model states rewards imagination.
defaults:
  - override /env: crafter
  - override /algo: dreamer

env:
  num_envs: 4  # Crafter worlds stepped as one batch: the policy acts on 4 frames at once
  length: 500  # episode cap (the demonstrations' length)
  size: 32  # frames of 32x32 pixels: a CPU budget (the thesis: 64)
algo:
  reward: ail  # adversarial imitation; the env's reward is never used
  disc_action: true  # D(s, a), as V-MAIL and AIRL score pairs: the expert's actions are rewarded where it takes them
  disc_head: per_action  # a logit per action from the state: D judges the move (a concat MLP ranked it at chance)
  disc_normalize: true  # standardised inputs: the gradient penalty in units where model states differ
  disc_action_negatives: 0.5  # half of D's negatives: expert states with another of its moves
  ail_reward: gail  # -ln(1 - D): above random at 30k (0.04 loops per episode against 0.01); AIRL's 0.02
  task: circle  # the expert and the metrics
  size: tiny  # a CPU world model (the thesis: medium, on a GPU)
  batch_size: 8  # chunks per update
  batch_length: 32  # steps per chunk
  imagine_starts: 64  # posterior states imagination starts from
collector:
  frames_per_batch: 8  # env steps between updates: replay ratio 8 x 32 / 8 = 32
total_frames: 100000  # env steps
eval_every: 20000  # frames between evaluations
eval_episodes: 16  # evaluation episodes (sampled, and again greedy)
eval_max_steps: 500  # steps per evaluation episode
checkpoint_every: 10000  # frames between checkpoints
buffer:
  size: 1000000  # replay capacity (frames on disk, memory-mapped)
