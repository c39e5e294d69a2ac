# Behaviour cloning: a conv policy trained on demonstrations with torchrl's BCLoss.
defaults:
  - bc_schema
  - _self_

name: bc  # learner family
task: wood  # circle, wood or survival: the expert that records the demonstrations, and the metrics
demos: null  # a demonstrations folder (reverie demos, or crafter .npz episodes); null: record them
demo_episodes: 16  # episodes to record when demos is null
demo_length: 500  # step cap of a recorded episode
steps: 2000  # gradient steps
batch_size: 64  # transitions per step
optim: {name: adam, lr: 0.0003, eps: 1.0e-08, betas: [0.9, 0.999], weight_decay: 0.0, grad_clip: null}  # the policy's optimiser (an optim node, as DQN's)
depth: 32  # encoder width
hidden: 256  # head width
eval_exploration: random  # evaluation episodes: random samples the policy (as DreamerV3), deterministic takes its mode
eval_greedy: true  # also evaluate the mode, logged beside under names ending in _greedy
