run:
  dir: ${paths.root_dir}/outputs/${task_name}/${now:%Y-%m-%d_%H-%M-%S-%f}
sweep:
  dir: ${paths.root_dir}/multirun/${task_name}/${now:%Y-%m-%d_%H-%M-%S-%f}
  subdir: ${hydra.job.num}
job:
  chdir: false
callbacks:
  prepare_mlflow_store:
    _target_: src.callbacks.sweep.PrepareMlflowStore
  mark_lost_job_killed:
    _target_: src.callbacks.sweep.MarkLostJobKilled
