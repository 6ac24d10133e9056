# @package _global_
# Table I of the paper, spelled out: 3000 examples, batch 4, up to 150 epochs, Adam (defaults),
# cross-entropy, 20% failures, one-hot (discrete) inputs, 3 LSTM layers x 50 units.
defaults:
  - override /encoding: discrete
  - override /model: lstm3

data:
  n_train: 3000
  batch_size: 4
  failure_p: 0.2
  disturb_p: 0.0
  maxlen: 30
trainer:
  max_epochs: 150
logger:
  run_name: paper-seed${seed}
