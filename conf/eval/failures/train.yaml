# The failures the checkpoint was trained with (the default profile). Each setting (src/task/world.py,
# FailureModel) says where a failure puts a cube; null takes the checkpoint's training data's value (the paper's
# model for a checkpoint that does not record it). The rates of slips and misplaces are eval.failure_p, and the
# people are the evaluation's to set, in every profile: eval.disturb_p and disturb_goal_p below.
name: train
misplace_radius: null
misplace_onto_special: null
misplace_same_cell: null
carry_drop_p: null
finish_fail_p: null
disturb_goal_p: 0.0
