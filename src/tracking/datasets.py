"""Generated data splits as MLflow datasets: a name, a digest (the cache key), the generator settings, a profile."""

from __future__ import annotations

import numpy as np
from mlflow.data.code_dataset_source import CodeDatasetSource
from mlflow.data.numpy_dataset import NumpyDataset


class GeneratedSplit(NumpyDataset):
    """A `NumpyDataset` whose profile is the split's own summary (episodes, steps, lengths, failures)."""

    def __init__(self, features: np.ndarray, settings: dict, name: str, digest: str, profile: dict):
        super().__init__(features, CodeDatasetSource(tags={k: str(v) for k, v in settings.items()}), name=name,
                         digest=digest)  # fmt: skip
        self._split_profile = profile

    @property
    def profile(self) -> dict:
        return self._split_profile


def log_splits(client, run_id: str, splits: dict[str, dict]) -> list[str]:
    """Log each ``{name: {features, settings, digest, profile}}`` as a dataset input of the run, with the split
    name as its context; splits the run already has (a resumed run) are not logged again."""
    from mlflow.entities import DatasetInput, InputTag
    from mlflow.utils.mlflow_tags import MLFLOW_DATASET_CONTEXT

    have = {(d.dataset.name, d.dataset.digest) for d in client.get_run(run_id).inputs.dataset_inputs}
    inputs = []
    for name, s in splits.items():
        if (name, s["digest"]) in have:
            continue
        ds = GeneratedSplit(s["features"], s["settings"], name, s["digest"], s["profile"])
        inputs.append(DatasetInput(ds._to_mlflow_entity(), tags=[InputTag(MLFLOW_DATASET_CONTEXT, name)]))
    if inputs:
        client.log_inputs(run_id, datasets=inputs)
    return [i.dataset.name for i in inputs]
