# @package _global_
# BC baseline on Crafter wood: a conv policy cloned from the scripted wood expert.
defaults:
  - override /env: crafter
  - override /algo: bc

env:
  length: 500  # evaluation episode cap
eval_every: 250  # gradient steps between evaluations (the untrained policy first)
eval_episodes: 8  # evaluation episodes
eval_max_steps: 500  # steps per evaluation episode
logger:
  log_every: 200  # gradient steps between logged rows
algo:
  task: wood  # the expert and the metrics
  steps: 1000  # gradient steps: collect_wood reaches 0.9-1.0 by 500 (BENCHMARKS.md, make train)
