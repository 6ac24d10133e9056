# Held-out failures, the widened model: misplaces up to two cells from the target and onto start cells or TEMP,
# and 5% of places dropping the cube on the way. Goal disturbances: eval.failures.disturb_goal_p (0 here).
defaults:
  - train

name: wide
misplace_radius: 2
misplace_onto_special: true
misplace_same_cell: false
carry_drop_p: 0.05
disturb_goal_p: 0.0
