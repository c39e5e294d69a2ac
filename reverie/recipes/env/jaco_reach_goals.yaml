# Jaco reaching a site from its front camera, with goal images.
defaults:
  - jaco_schema
  - _self_

name: jaco  # registry name in reverie.envs.ENVS
task: reach_site_vision  # dm_control.manipulation task
size: 48  # image height and width in pixels
time_limit: 10.0  # seconds per episode (control step 0.04 s): 250 steps, the task's own
goals: true  # goal images of the hand at the goal site
