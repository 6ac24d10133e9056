"""Generated data splits as MLflow datasets: a name, a digest (the cache key), the generator settings, a profile."""

from __future__ import annotations

import numpy as np
from mlflow.data.code_dataset_source import CodeDatasetSource
from mlflow.data.numpy_dataset import NumpyDataset


class GeneratedSplit(NumpyDataset):
    """A `NumpyDataset` whose profile is the split's own summary (episodes, steps, lengths, failures)."""

    def __init__(self, features: np.ndarray, settings: dict, name: str, digest: str, profile: dict):
        super().__init__(
            features, CodeDatasetSource(tags={k: str(v) for k, v in settings.items()}), name=name, digest=digest
        )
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
        _log_inputs(client, run_id, inputs)
    return [i.dataset.name for i in inputs]


# How each backend store words the unique-key failure of a dataset insert: sqlite, PostgreSQL, MySQL.
_DUPLICATE_KEY = ("UNIQUE constraint failed", "duplicate key value violates unique constraint", "Duplicate entry")


def _log_inputs(client, run_id: str, inputs: list, attempts: int = 5) -> None:
    """``client.log_inputs``, retried when another process inserted the same dataset first.

    MLflow's SQL store looks a dataset up by (experiment, name, digest) and inserts it when missing; two
    sweep jobs logging one split (the long split is the same for every failure_p) can both miss it, and the
    second insert fails on the unique key, on a sqlite file as on a server over PostgreSQL. On the retry the
    lookup finds the other's row and links to it.
    """
    import time

    from mlflow.exceptions import MlflowException

    for attempt in range(attempts):
        try:
            client.log_inputs(run_id, datasets=inputs)
            return
        except MlflowException as exc:
            text = str(exc)
            duplicate = "datasets" in text and any(m in text for m in _DUPLICATE_KEY)
            if not duplicate or attempt == attempts - 1:
                raise
            time.sleep(0.05 * (attempt + 1))
