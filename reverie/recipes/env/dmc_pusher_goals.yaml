# dm_control manipulator bring_ball at 48 px with goal images: the pushing analogue.
defaults:
  - dmc_schema
  - _self_

name: dmc  # registry name in reverie.envs.ENVS
domain: manipulator  # dm_control suite domain
task: bring_ball  # move the ball to its target
size: 48  # image height and width in pixels
camera: 0  # camera id to render
frame_skip: 2  # physics steps per agent step
time_limit: 4.0  # seconds per episode: 100 agent steps
goals: true  # goal images of the ball at its goal position
