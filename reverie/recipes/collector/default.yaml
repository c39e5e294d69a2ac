# One collector process.
defaults:
  - collector_schema
  - _self_

frames_per_batch: 100  # frames per collected batch
workers: 1  # env workers; above 1 uses MultiSyncCollector (local) or that many Ray actors
backend: local  # local (processes of this machine) or ray (workers as Ray actors)
ray_address: null  # with backend=ray: null starts a local Ray; auto or HOST:PORT joins a cluster
