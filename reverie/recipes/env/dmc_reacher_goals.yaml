# dm_control reacher at 48 px with goal images: Visual Reacher.
defaults:
  - dmc_schema
  - _self_

name: dmc  # registry name in reverie.envs.ENVS
domain: reacher  # dm_control suite domain
task: easy  # the domain's task
size: 48  # image height and width in pixels (the VAE takes 48 or 64)
camera: 0  # camera id to render
frame_skip: 2  # physics steps per agent step
time_limit: 2.0  # seconds per episode: 50 agent steps
goals: true  # sample a goal state per episode, render its image, expose its true position
