# @package _global_
# The robust recipe trained with disturbances: after each action, with probability 0.1, a person
# moves a resting cube to a random free cell; the expert reacts and still completes the swap.
# Rollouts for checkpoint selection meet the same disturbances. The executor's report does not
# announce a moved cube, so the network must see it in the positions: robust's 3x50 network and 10
# epochs fall short here, the 128-unit one over 20 epochs does not (docs/performance.md).
defaults:
  - robust
  - override /model: lstm3_wide

data:
  disturb_p: 0.1
trainer:
  max_epochs: 20
logger:
  run_name: disturbances
