# metrics.csv always; csv besides.
defaults:
  - logger_schema
  - _self_

backend: csv  # csv, wandb or tensorboard
project: reverie  # project name (wandb)
log_every: 1000  # frames between logged rows
video: true  # record an evaluation video
progress: true  # show a tqdm progress bar
