# @package _global_
# Action-based state construction: learn on the grid, merge cells by greedy action, learn again.
# The learner is qlearn_shoot_lem's, so that the two rows of Table 1 differ only in the states.
defaults:
  - override /env: soccer_shoot_wide
  - override /algo: qlearn

total_frames: 120000  # actions in all, both stages
eval_every: 30000  # actions between evaluations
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
  states: actions  # merge the grid's cells that share a greedy action
  construct_frames: 60000  # actions on the grid before the merge; the rest on the merged states
  lem: true  # easy missions first, in both stages
  lem_step: 0.1  # mission levels 0, 0.1, ..., 1
  lem_window: 20  # trials per success-rate window
  lem_threshold: 0.3  # training success rate (with exploration) that opens the next level
  # qlearn_shoot_lem's additions to the paper's update (BENCHMARKS.md, issue 12)
  gamma: 0.95  # per action
  temperature_relative: true  # the temperature a share of each state's value spread
  temperature_init: 0.5  # the best action e^2 times as likely as the worst, at the start
  temperature_end: 0.1  # ... e^10 at the end
  n_steps: 30  # 30-action returns
  demo_trials: 200  # the true-state controller's trials, replayed beside the agent's own
  failure_penalty: 1.0  # a trial that ends without a goal (the robot off the field) costs 1
