# Memory-mapped replay in the run folder, uint8 pixels on disk.
defaults:
  - buffer_schema
  - _self_

size: 100000  # transitions kept
prefetch: 0  # batches sampled ahead in a background thread; 0: none
