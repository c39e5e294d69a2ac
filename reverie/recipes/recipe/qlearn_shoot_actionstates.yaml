# @package _global_
# Action-based state construction: learn on the grid, merge cells by greedy action, learn again.
# The learner, budget and trials are qlearn_shoot_lem's, so that the two rows of Table 1 differ
# only in the states.
defaults:
  - qlearn_shoot_lem
  - _self_

algo:
  states: actions  # merge the grid's cells that share a greedy action
  construct_frames: 60000  # actions on the grid before the merge; the rest on the merged states
