# @package _global_
# The recipe for N cubes, any permutation: the paper's recurrent core (3 LSTM layers x 50 units) behind a set encoder
# over the cubes' tokens and a pointer head (model=set_lstm3, encoding=set), trained on 2 to 4 cubes mixed and run on
# any count; robust's failure model (the widened one at failure_p 0.3, with the executor's report) and its people.
defaults:
  - override /task: permute
  - override /encoding: set
  - override /model: set_lstm3
  - override /scheduler: cosine
  - override /callbacks: rollout

task:
  n_cubes: [2, 3, 4]
  goals: derangement
encoding:
  failure_signal: true
data:
  n_train: 40000
  n_val: 1000
  batch_size: 64
  failure_p: 0.3
  disturb_p: 0.1
  misplace_radius: 2
  misplace_onto_special: true
  carry_drop_p: 0.05
  # Per cube on its goal: with up to four cubes home, robust's 0.1 would make episodes of hundreds of steps.
  disturb_goal_p: 0.05
  maxlen: 80
  long_min_len: 81
  long_max_len: 200
  generator: batched
model:
  optimizer:
    lr: 0.003
scheduler:
  eta_min: 5.0e-5
threads: null
trainer:
  max_epochs: 12
callbacks:
  # Closed-loop success every epoch, logged (rollout/success_rate); the checkpoint is chosen on validation
  # accuracy: from the third epoch on, the 2,000 episodes all but saturate, and ties would keep an early epoch.
  grid_rollout:
    episodes: 2000
    failure_p: 0.2
    max_steps: 200
  model_checkpoint:
    monitor: val/action_acc
logger:
  run_name: permute-seed${seed}
