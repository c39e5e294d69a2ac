# Jaco arm reaching a site, from its front camera.
defaults:
  - jaco_schema
  - _self_

name: jaco  # registry name in reverie.envs.ENVS
task: reach_site_vision  # dm_control.manipulation task
size: 64  # image height and width in pixels
time_limit: 10.0  # seconds per episode (control step 0.04 s): 250 steps, the task's own
