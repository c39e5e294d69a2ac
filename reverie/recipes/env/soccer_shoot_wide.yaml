# RoboCup shooting through a wide lens (150 degrees across), rendering-free: the wide designs'.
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
keeper: false  # no goal keeper
keeper_speed: 1.0  # keeper speed as a fraction of the robot's (unused without a keeper)
mission: 1.0  # start difficulty: 0 ball before the goal, 1 anywhere (LEM moves it during training)
reward_mode: shoot  # 3.0 on a goal, else 0
time_limit: 500  # primitive steps before a trial is truncated
frame_skip: 5  # physics steps of 0.01 s per primitive step
