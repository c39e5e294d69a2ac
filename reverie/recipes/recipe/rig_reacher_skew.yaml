# @package _global_
# RIG on Visual Reacher with the best goal setting measured here (BENCHMARKS.md, issue 13):
# an 8-D, beta-0.05 VAE held to the blurred images' distances (the isometry term), training
# goals drawn from replay with Skew-Fit's weights instead of the prior, and rollout + future
# relabelling. It departs from the paper's imagined goals; rig_reacher keeps them.
defaults:
  - override /env: dmc_reacher_goals
  - override /algo: rig

total_frames: 50000  # env frames in all (the budget the setting was measured at)
eval_every: 5000  # frames between evaluations
eval_max_steps: 50  # steps per evaluation episode (the episode length)
checkpoint_every: 5000  # frames between checkpoints
buffer:
  size: 100000  # transitions kept
collector:
  frames_per_batch: 50  # one episode per batch
algo:
  latent_dim: 8
  beta: 0.05
  vae_isometry: 100.0  # weight of the stress to the 8 px-blurred images' distances
  # stored frames drawn with density ** goal_skew (-1). The runs in BENCHMARKS.md read the
  # latents' dimension 2.5 where it is 2.0 (fixed since): their skew was as -1.25 is now
  train_goals: skew
  relabel: [0.5, 0.5, 0.0, 0.0]  # rollout, future, prior, buffer
