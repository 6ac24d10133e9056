# @package _global_
# Our recipe for closed-loop reliability, in under 3 minutes on 2 CPU cores: the paper's network
# (3 LSTM layers x 50 units) given the executor's report of the last action (encoding.failure_signal),
# 40,000 episodes drawn at a higher failure rate (0.3, so recoveries are frequent in the data), batch 64,
# cosine-annealed Adam over 10 epochs, and the checkpoint chosen on closed-loop grid success (2,000
# batched episodes at failure_p 0.2 after every epoch) rather than on teacher-forced accuracy, as
# robomimic does. Measurements, and the recipe this replaced: docs/performance.md.
defaults:
  - override /encoding: discrete
  - override /model: lstm3
  - override /scheduler: cosine
  - override /callbacks: rollout

encoding:
  failure_signal: true
data:
  n_train: 40000
  n_val: 1000
  batch_size: 64
  failure_p: 0.3
model:
  optimizer:
    lr: 0.003
scheduler:
  eta_min: 5.0e-5
# Batches this large run faster on all cores (docs/benchmarks.md).
threads: null
trainer:
  max_epochs: 10
callbacks:
  grid_rollout:
    episodes: 2000
    failure_p: 0.2
logger:
  run_name: robust
