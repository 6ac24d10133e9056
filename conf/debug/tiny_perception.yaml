# @package _global_
# A real but tiny train_perception.py run (1 epoch on a few frames of one robot), logged to MLflow: for tests.
data:
  source:
    robots: [Panda]
    workers: 1
  n_train: 64
  n_val: 16
  n_test: 16
  n_arm: 8
  batch_size: 16
trainer:
  max_epochs: 1
callbacks:
  progress_bar: null
