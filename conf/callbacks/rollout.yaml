# Default callbacks plus closed-loop grid rollouts every epoch, and checkpoint selection on their
# success rate (robomimic style): `python train.py callbacks=rollout`.
defaults:
  - default

grid_rollout:
  _target_: src.training.callbacks.GridRollout
  episodes: 200
  every_n_epochs: 1
  failure_p: ${data.failure_p}
  disturb_p: ${data.disturb_p}
  max_steps: 100
model_checkpoint:
  monitor: rollout/success_rate
