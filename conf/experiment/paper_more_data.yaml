# @package _global_
# The paper recipe with ten times the generated data and a third of its optimizer steps: 30,000
# examples x 5 epochs at batch 4 (37,500 steps) instead of 3,000 x 150 (112,500). It isolates the
# one change that lifts the paper recipe past its accuracy floor: unique data, not more compute.
defaults:
  - paper

data:
  n_train: 30000
trainer:
  max_epochs: 5
logger:
  run_name: paper-more-data-seed${seed}
