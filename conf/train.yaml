# Training entry point: `python train.py [group=option] [key=value]`; `-m` for sweeps.
defaults:
  - _self_
  - task: swap
  - data: default
  - encoding: discrete
  - model: lstm3
  - scheduler: none
  - trainer: default
  - callbacks: default
  - logger: mlflow
  - paths: default
  - hydra: default
  # Off by default; select one with experiment=<name>, debug=<name>.
  - experiment: null
  - hparams_search: null
  - debug: null

task_name: train
seed: 0
# Torch intra-op threads; null = every core this process may use (its CPU affinity: a SLURM allocation, taskset).
# 1 by default: batch-4 steps are too small to split (docs/benchmarks.md), and parallel sweep jobs do not
# oversubscribe the cores. Large-batch recipes set null.
threads: 1
# Continue an interrupted run: resume=true finds the newest unfinished run with this same config
# (under paths.resume_search_dirs); ckpt_path=<.../last.ckpt> names one. Either continues the
# same MLflow run.
resume: false
ckpt_path: null
# Test the best checkpoint on the test and long splits after fitting.
test: true
# The metric train() returns to an optimising sweeper.
optimized_metric: val/action_acc
