# The paper's failure model, whatever the checkpoint was trained with: a misplaced cube lands on a free
# 8-neighbour of its target that is not a start cell or TEMP; no drops on the way, no goal disturbances.
defaults:
  - train

name: paper
misplace_radius: 1
misplace_onto_special: false
misplace_same_cell: false
carry_drop_p: 0.0
disturb_goal_p: 0.0
