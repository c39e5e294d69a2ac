# One collector process.
defaults:
  - collector_schema
  - _self_

frames_per_batch: 100  # frames per collected batch
workers: 1  # env processes; above 1 uses MultiSyncCollector
