# RoboCup shooting from the 64x48 camera image: blobs are segmented from the pixels.
defaults:
  - soccer_schema
  - _self_

name: soccer_shoot  # registry name in reverie.envs.ENVS
width: 64  # camera image width in pixels
height: 48  # camera image height in pixels
render: true  # render pixels (tabular recipes then read the blobs off them with ColorBlobs)
keeper: false  # no goal keeper
keeper_speed: 1.0  # keeper speed as a fraction of the robot's (unused without a keeper)
mission: 1.0  # start difficulty: 0 ball before the goal, 1 anywhere
reward_mode: shoot  # 3.0 on a goal, else 0
time_limit: 500  # primitive steps before a trial is truncated
frame_skip: 5  # physics steps of 0.01 s per primitive step
