# @package _global_
# Our recipe for closed-loop reliability, the one to use: the paper's network (3 LSTM layers x 50 units), given
# the executor's report of the last action (encoding.failure_signal) and the episode's start cells
# (encoding.start_cells, read from the first observation), trained on 40,000 episodes of the widened failure
# model at a higher failure rate (0.3), with people moving cubes (disturb_p 0.1, and each cube resting on its goal
# with disturb_goal_p 0.1), batch 64, cosine-annealed Adam over 20 epochs, the checkpoint chosen on closed-loop grid
# success in that same world (2,000 batched episodes at failure_p 0.2 after every epoch), as robomimic does.
# Held-out scores, the trials behind each choice, and the recipes this replaced: docs/performance.md.
defaults:
  - override /encoding: discrete
  - override /model: lstm3
  - override /scheduler: cosine
  - override /callbacks: rollout

encoding:
  failure_signal: true
  start_cells: true
data:
  n_train: 40000
  n_val: 1000
  batch_size: 64
  failure_p: 0.3
  disturb_p: 0.1
  misplace_radius: 2
  misplace_onto_special: true
  carry_drop_p: 0.05
  disturb_goal_p: 0.1
  # Disturbed episodes run longer: at these rates 76% of them end within 30 steps, 96% within 60.
  maxlen: 60
  long_min_len: 61
  long_max_len: 150
  # All episodes at once: the same distribution, ~15x faster to draw (docs/benchmarks.md, "generator").
  generator: batched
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
    episodes: 2000
    failure_p: 0.2
logger:
  run_name: robust-seed${seed}
