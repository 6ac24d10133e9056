# @package _global_
# Our recipe for the paper's accuracy in little wall time on 2 CPU cores: the generator is free,
# so draw 10x the data; a wider net (128 units) with a larger batch (32) and a higher learning rate
# (5e-3) annealed by cosine; stop as soon as validation action accuracy passes 0.9995.
defaults:
  - override /encoding: discrete
  - override /model: lstm3_wide
  - override /callbacks: early_stopping

data:
  n_train: 10000
  batch_size: 32
  failure_p: 0.2
model:
  optimizer:
    lr: 0.005
  scheduler:
    _target_: torch.optim.lr_scheduler.CosineAnnealingLR
    _partial_: true
    T_max: ${trainer.max_epochs}
    eta_min: 1.0e-4
# Batches this large run faster on all cores (~25% per step on 2 cores, measured).
threads: null
trainer:
  max_epochs: 20
logger:
  run_name: fast
