# Two env workers as Ray actors (torchrl's RayCollector); needs the distributed extra.
defaults:
  - collector_schema
  - _self_

frames_per_batch: 100  # frames per collected batch, split evenly over the workers
workers: 2  # Ray actors, one env each
backend: ray  # workers as Ray actors; policy weights reach them before every batch
ray_address: null  # null starts a local Ray; auto or HOST:PORT joins a cluster
