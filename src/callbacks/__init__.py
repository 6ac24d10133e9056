"""Callbacks: Lightning's for a training run (`GridRollout`, `TimeToTarget`, `FitTimer`,
`EndWithParentProcess`) and Hydra's for a sweep
(`PrepareMlflowStore`)."""
