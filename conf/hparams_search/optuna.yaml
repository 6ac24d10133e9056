# @package _global_
# Optuna (TPE) over learning rate, batch size and width, maximising `optimized_metric`
# (val/action_acc by default; set optimized_metric=rollout/success_rate with callbacks=rollout):
#   python train.py -m hparams_search=optuna hydra.sweeper.n_trials=20
# With a storage the study outlasts the command: run again, it goes on to n_trials; n_jobs trials at a time
# share it through any launcher (docs/scale-out.md):
#   python train.py -m hparams_search=optuna hydra.sweeper.storage=sqlite:///optuna.db
defaults:
  - override /hydra/sweeper: optuna_study

optimized_metric: val/action_acc

hydra:
  mode: MULTIRUN
  sweeper:
    # sqlite:///optuna.db for one machine, postgresql+psycopg://user:password@host/db for a team; null: in memory.
    storage: null
    study_name: swap-cubes
    n_jobs: 1
    direction: maximize
    n_trials: 20
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: ${seed}
      n_startup_trials: 5
    params:
      model.optimizer.lr: interval(0.0005, 0.01)
      data.batch_size: choice(4, 8, 16, 32)
      model.net.hidden_size: choice(32, 50, 64, 128)
