# The expert dataset generator (src/data). Splits are cached under paths.cache_dir, keyed by a
# hash of these settings, so a rerun does not regenerate.
_target_: src.data.datamodule.ExpertDataModule
grid_size: 10
# Probability that an action fails (paper: 0.2). pick_fail_p / place_fail_p override it per kind.
failure_p: 0.2
pick_fail_p: null
place_fail_p: null
# Probability, after each action, that a person moves a resting cube (paper recipe: 0).
disturb_p: 0.0
# A wider failure model (src/task/world.py, FailureModel); these values are the paper's. A misplaced cube lands
# within misplace_radius cells of its target (1: the 8 neighbours), on a start cell or TEMP only with
# misplace_onto_special; carry_drop_p: a place drops the cube near its path instead; disturb_goal_p: after each
# action, each cube resting on its goal is moved with this probability, on top of disturb_p.
misplace_radius: 1
misplace_onto_special: false
carry_drop_p: 0.0
disturb_goal_p: 0.0
# Longest training/val/test sequence (paper: 30); longer episodes are redrawn.
maxlen: 30
n_train: 3000
n_val: 500
n_test: 1000
# The long split: lengths long_min_len..long_max_len, never seen in training, drawn at a
# higher failure rate so that such lengths are common.
n_long: 1000
long_min_len: 31
long_max_len: 100
long_failure_p: 0.5
long_disturb_p: ${.disturb_p}
batch_size: 4
eval_batch_size: 500
seed: ${seed}
# reference: one episode at a time (src/task/world.py; every run in the README used it). batched: all
# episodes at once (src/task/batch_world.py), the same distribution but other episodes for a seed,
# so it is opt-in. Speeds: docs/benchmarks.md, "generator".
generator: reference
cache_dir: ${paths.cache_dir}
