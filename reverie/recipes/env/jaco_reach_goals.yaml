# Jaco reaching a site from its front camera, with goal images.
defaults:
  - jaco_schema
  - _self_

name: jaco  # registry name in reverie.envs.ENVS
task: reach_site_vision  # dm_control.manipulation task
size: 48  # image height and width in pixels
goals: true  # goal images of the hand at the goal site
