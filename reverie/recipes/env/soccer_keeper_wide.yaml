# Shooting past a goal keeper that chases the robot half the time, through the wide lens.
defaults:
  - soccer_schema
  - _self_

name: soccer_shoot  # registry name in reverie.envs.ENVS
width: 128  # camera image width in pixels (the far ball still covers a pixel)
height: 96  # camera image height in pixels
fovy: 140.0  # vertical field of view in degrees: 150 degrees across at 4:3
camera_height: 0.25  # metres: above the ball's top, looking down on a ball the robot pushes
keep_ball_in: false  # the ball leaving the field ends the trial (true: unseen walls keep it in)
render: false  # false: no pixels, the blobs come from the camera's geometry (fast)
keeper: true  # a goal keeper slides along the goal line
keeper_speed: 1.0  # keeper speed as a fraction of the robot's full speed
mission: 1.0  # start difficulty: 1 ball and robot anywhere
reward_mode: shoot  # 3.0 on a goal; the avoiding stage switches to -1.0 per collision
time_limit: 500  # primitive steps before a trial is truncated
frame_skip: 5  # physics steps of 0.01 s per primitive step
