# @package _global_
# Our recipe for closed-loop reliability: 40,000 episodes drawn at a higher failure rate (0.3, so
# recoveries are frequent in the data), 128 units, batch 64, cosine-annealed Adam, and the checkpoint
# chosen on closed-loop grid success (300 episodes at failure_p 0.2 after every epoch) rather than on
# teacher-forced accuracy, as robomimic does.
defaults:
  - override /encoding: discrete
  - override /model: lstm3_wide
  - override /scheduler: cosine
  - override /callbacks: rollout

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
  max_epochs: 20
callbacks:
  grid_rollout:
    episodes: 300
    failure_p: 0.2
logger:
  run_name: robust
