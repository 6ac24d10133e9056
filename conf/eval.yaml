# Closed-loop evaluation: `python evaluate.py checkpoint=<path or runs:/<run_id>> [env=robosuite] [overrides]`.
defaults:
  - _self_
  # The task the episodes are of: none (the checkpoint's own), or task=swap / task=permute task.n_cubes=N ...
  - task: null
  - eval/failures: train
  - env: grid
  - logger: mlflow
  - paths: default
  - hydra: default

task_name: eval
# A train.py checkpoint (.ckpt), runs:/<training run id> (its best checkpoint), or a registered model:
# models:/<name>/<version> or models:/<name>@<alias>.
checkpoint: null
# One thread: decision latency is reported for a single CPU thread.
threads: 1

eval:
  episodes: 1000
  # Injected failures, on the grid and on the arm alike; pick_fail_p / place_fail_p override per kind.
  failure_p: 0.2
  pick_fail_p: null
  place_fail_p: null
  disturb_p: 0.0
  # Decisions an episode may take; null: the task's budget (100 for the swap, 50 per cube for a permute task).
  max_steps: null
  seed: 0
  # Processes for the episodes, each with its own env; results do not depend on it. null: every core this
  # process may use on the arm (its CPU affinity: a SLURM allocation, taskset), one on the grid (its episodes
  # take microseconds).
  workers: null
  # Policies evaluated on the same seeded episodes as the checkpoint: expert (oracle), pddl (FF-Replan).
  baselines: [expert, pddl]
  # Grid only: step all episodes of the network and the expert as one batch (10-20x faster; other
  # episodes for the seed, the same distribution; no episodes.jsonl rows or latencies for them).
  batched: false
  # Where the batched network runs: auto (CUDA when torch sees a GPU, else the CPU), cpu or cuda. One episode at a
  # time the planner always decides on the CPU, in NumPy: for one row that is faster than any device.
  device: auto
  # Robustness sweeps: success against each listed value (null: no sweep); plots go to MLflow.
  sweep:
    failure_p: null
    disturb_p: null
    episodes: 1000
  # Further checkpoints evaluated beside `checkpoint`, as {label: path}.
  compare_checkpoints: {}
  # Go on with an interrupted evaluation (its episodes.jsonl, summary.json and MLflow run) instead of starting
  # again: the one in hydra.run.dir, else the newest unfinished one of the same checkpoint, eval.* and env.*
  # under paths.resume_search_dirs.
  resume: false
