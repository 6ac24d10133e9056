# The nastiest failures we designed: the widened model, plus every misplace at one target onto the same wrong
# cell, the place that would complete the swap failing half the time, 10% drops on the way, and a person moving
# each finished cube with probability 0.05 per step (on top of eval.disturb_p).
defaults:
  - wide

name: adversarial
misplace_same_cell: true
carry_drop_p: 0.1
finish_fail_p: 0.5
disturb_goal_p: 0.05
