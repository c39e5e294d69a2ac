# The root of every recipe: the groups, then the run-wide keys. A recipe in recipe/ overrides them.
defaults:
  - run_schema  # the dataclass schema that checks every key below
  - _self_
  - env: crafter  # which environment (env/*.yaml)
  - algo: dqn  # which learner (algo/*.yaml)
  - collector: default  # how frames are collected (collector/*.yaml)
  - buffer: default  # the replay buffer (buffer/*.yaml)
  - logger: csv  # where metrics go besides metrics.csv (logger/*.yaml)
  - recipe: null  # the recipe to run: reverie train recipe=NAME

seed: 0  # seeds torch, the envs and the collector
total_frames: 100000  # env frames to collect in all
eval_every: 10000  # frames between evaluations
eval_episodes: 4  # episodes per evaluation
eval_max_steps: 1000  # step cap of one evaluation episode
checkpoint_every: 10000  # frames between checkpoints (also written at the end and on Ctrl-C)
run_dir: null  # the run folder; null: runs/DATE/TIME
resume: null  # a run folder to continue from its last checkpoint
device: cpu  # torch device for the learner
threads: 1  # torch intra-op threads (1 acts fastest on a small CPU); null: torch default

hydra:
  run:
    dir: ${reverie_run_dir:${resume},${run_dir}}  # the resumed run, else run_dir, else runs/DATE/TIME
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}  # one folder per sweep
    subdir: ${hydra.job.num}  # one run folder per job
  job:
    chdir: false  # paths on the command line stay relative to where you ran reverie
