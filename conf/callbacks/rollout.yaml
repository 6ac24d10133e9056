# Default callbacks plus closed-loop grid rollouts every epoch, and checkpoint selection on their
# success rate (robomimic style): `python train.py callbacks=rollout`.
defaults:
  - default

grid_rollout:
  _target_: src.callbacks.rollout.GridRollout
  episodes: 1000
  every_n_epochs: 1
  failure_p: ${data.failure_p}
  disturb_p: ${data.disturb_p}
  # Where failures put a cube: the training data's (src/task/world.py, FailureModel).
  failures:
    misplace_radius: ${data.misplace_radius}
    misplace_onto_special: ${data.misplace_onto_special}
    carry_drop_p: ${data.carry_drop_p}
    disturb_goal_p: ${data.disturb_goal_p}
  max_steps: 100
  # The training data's task.
  task: ${task}
  # All episodes as one batch (about 50x faster than one at a time; other episodes for the seed, the
  # same distribution). false: one at a time through GridWorld, as before.
  batched: true
model_checkpoint:
  monitor: rollout/success_rate
