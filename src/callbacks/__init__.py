"""Callbacks: Lightning's for a training run (`GridRollout`, `TimeToTarget`, `FitTimer`) and Hydra's for a sweep
(`PrepareMlflowStore`)."""
