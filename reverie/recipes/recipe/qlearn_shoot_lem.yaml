# @package _global_
# Tabular shooting with Learning from Easy Missions: the start moves from the goal mouth outwards.
defaults:
  - override /env: soccer_shoot_wide
  - override /algo: qlearn

total_frames: 120000  # actions in all (about 600 000 primitive steps, 15 minutes alone here)
eval_every: 30000  # actions between evaluations (always from arbitrary starts)
eval_episodes: 50  # trials per evaluation
eval_max_steps: 500  # action cap of one evaluation trial
checkpoint_every: 30000  # actions between checkpoints
env:
  keep_ball_in: true  # the paper's trials: a goal or the robot off the field; the ball stays in
collector:
  frames_per_batch: 10  # actions per collected batch
logger:
  log_every: 750  # actions between log rows
  video: false  # rendering-free: no frames to film
algo:
  design: wide_near  # the ball-goal bins of the wide lens with near-ball sizes (ceiling 90-92 %)
  lem: true  # start easy, harder as the success rate rises
  lem_step: 0.1  # mission levels 0, 0.1, ..., 1: a jump of 0.25 stalls the learner
  lem_window: 20  # trials per success-rate window
  lem_threshold: 0.3  # training success rate (with exploration) that opens the next level
  # what the field adds to the paper's update (BENCHMARKS.md, issue 12): each measured against it
  gamma: 0.95  # per action: a trial from anywhere takes 40-60 actions, where 0.8 leaves ~1e-6
  temperature_relative: true  # the temperature a share of each state's value spread
  temperature_init: 0.5  # the best action e^2 times as likely as the worst, at the start
  temperature_end: 0.1  # ... e^10 at the end
  n_steps: 30  # 30-action returns: nearer Monte Carlo, which aliased states bias less
  demo_trials: 200  # the true-state controller's trials, replayed beside the agent's own
  failure_penalty: 1.0  # a trial that ends without a goal (the robot off the field) costs 1
