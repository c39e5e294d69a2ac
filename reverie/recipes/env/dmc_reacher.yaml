# dm_control reacher easy from pixels.
defaults:
  - dmc_schema
  - _self_

name: dmc  # registry name in reverie.envs.ENVS
domain: reacher  # dm_control suite domain
task: easy  # the domain's task
size: 64  # image height and width in pixels
camera: 0  # camera id to render
frame_skip: 1  # physics steps per agent step (rewards summed)
