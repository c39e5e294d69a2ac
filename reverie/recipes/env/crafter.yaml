# Crafter from 64x64 pixels, 17 one-hot actions.
defaults:
  - crafter_schema
  - _self_

name: crafter  # registry name in reverie.envs.ENVS
size: 64  # image height and width in pixels
length: 10000  # episode time limit in steps (truncated after it)
num_envs: null  # envs stepped together as one batch in this process; null: a single env
reward: crafter  # crafter's own reward, or an achievement's name (+1 each time it repeats)
