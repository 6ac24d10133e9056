model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: best
  monitor: val/action_acc
  mode: max
  save_top_k: 1
  save_last: false
  auto_insert_metric_name: false
# The newest epoch, always (Lightning 2.6's save_last only refreshes when the best improves).
last_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  every_n_epochs: 1
  enable_version_counter: false
progress_bar:
  _target_: lightning.pytorch.callbacks.TQDMProgressBar
  refresh_rate: 25
time_to_target:
  _target_: src.callbacks.timing.TimeToTarget
  monitor: val/action_acc
  target: 0.973
