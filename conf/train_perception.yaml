# The learned board encoder of the camera observer (env/perception=learned; docs/perception.md):
# `python train_perception.py [group=option] [key=value]`. The same training run as train.py's (resume, MLflow,
# the trainer presets), on rendered frames labelled by the simulator.
defaults:
  - frames@data: default
  - board_encoder@model: cnn
  - trainer: default
  - callbacks: default
  - logger: mlflow
  - paths: default
  - hydra: default
  - _self_            # after the presets: this file's callbacks and logger settings win
  - debug: null

task_name: train_perception
seed: 0
# null: every core this process may use (batches of 64 frames are worth splitting).
threads: null
resume: false
ckpt_path: null
test: true
optimized_metric: val/frame_acc

trainer:
  max_epochs: 20
callbacks:
  model_checkpoint:
    monitor: val/frame_acc
  time_to_target:
    monitor: val/frame_acc
    target: 0.995
logger:
  experiment_name: swap-cubes-perception
  run_name: board_encoder
