# DQN from pixels with torchrl's DQNLoss, epsilon-greedy exploration and a soft target network.
defaults:
  - dqn_schema
  - _self_

name: dqn  # learner family
gamma: 0.99  # discount
double_dqn: true  # double-DQN targets
loss_function: smooth_l1  # TD error penalty: l1, l2 or smooth_l1
batch_size: 32  # transitions per gradient step
updates_per_batch: 1  # gradient steps per collected batch
init_random_frames: 1000  # frames collected with a uniform random policy before learning
eps_init: 1.0  # initial exploration epsilon
eps_end: 0.05  # final exploration epsilon
eps_frames: 10000  # frames over which epsilon anneals
tau: 0.005  # soft target update rate
depth: 32  # channels of the first conv layer (doubled each layer)
hidden: 256  # width of the Q head
optim:
  name: adam  # adam, adamw or sgd
  lr: 0.0001  # learning rate
  eps: 1.0e-08  # Adam epsilon
  betas: [0.9, 0.999]  # Adam moment decays
  weight_decay: 0.0  # L2 penalty
  grad_clip: 10.0  # gradient norm clip; null: none
