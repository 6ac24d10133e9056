# Every visible GPU, one process each: python train.py trainer=ddp. Spawned, not Lightning's subprocess launcher:
# that would run all of train.py again per GPU, and the run's directory, lock and MLflow run belong to one process.
# data.batch_size is the global batch; each process takes its share of every batch (src/data/datamodule.py).
defaults:
  - gpu

strategy: ddp_spawn
devices: -1
num_nodes: 1
