# @package _global_
# Our recipe for the paper's accuracy in little wall time on 2 CPU cores: the paper's own network
# (3 LSTM layers x 50 units), 10,000 episodes (the generator is free), batch 64 instead of 4 and a
# 20x learning rate (2e-2) annealed by cosine; stop as soon as validation action accuracy passes
# 0.9995. Batch and rate were chosen on time to val/action_acc >= 0.973 (docs/performance.md).
# One thread, so parallel sweep jobs do not oversubscribe the cores.
defaults:
  - override /encoding: discrete
  - override /model: lstm3
  - override /scheduler: cosine
  - override /callbacks: early_stopping

data:
  n_train: 10000
  batch_size: 64
  failure_p: 0.2
model:
  optimizer:
    lr: 0.02
threads: 1
trainer:
  max_epochs: 20
logger:
  run_name: fast-seed${seed}
