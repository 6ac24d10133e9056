"""task=swap is the task it was before tasks were a setting: the generators' bytes and the datasets' cache keys,
as recorded by the code before the N-cube world (tests/golden/swap_task.json; the golden records are the third
check, tests/test_golden.py)."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from src.data.generator import GENERATORS
from src.task.world import failure_model
from tests.helpers import REPO, compose_train

RECORD = json.loads((REPO / "tests" / "golden" / "swap_task.json").read_text())
WIDE_PEOPLE = dict(disturb_p=0.1, misplace_radius=2, misplace_onto_special=True, carry_drop_p=0.05, disturb_goal_p=0.1)
# (generator, failure model, episodes, length window) per recorded setting.
SETTINGS = {
    "paper": ("reference", failure_model(0.2), 400, (7, 30)),
    "people_wide": ("reference", failure_model(0.3, **WIDE_PEOPLE), 400, (7, 60)),
    "batched_robust": ("batched", failure_model(0.3, **WIDE_PEOPLE), 2000, (7, 60)),
    "long": ("reference", failure_model(0.5), 100, (31, 100)),
}


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("setting", sorted(SETTINGS))
def test_the_swap_generators_give_the_recorded_bytes(setting):
    generator, failures, n, (lo, hi) = SETTINGS[setting]
    arrays = GENERATORS[generator](n, 10, failures, [0, 0], lo, hi)
    assert _digest(arrays) == RECORD["generator_sha256"][setting]


@pytest.mark.parametrize("experiment", ["paper", "fast", "robust", "paper_keras"])
def test_the_swap_recipes_keep_their_cache_keys(experiment, tmp_path):
    """The key each split of each swap recipe caches under: a changed key would mean other data."""
    import hydra

    from src.data.cache import config_key

    cfg = compose_train([f"experiment={experiment}"], tmp_path)
    encoder = hydra.utils.instantiate(cfg.encoding)
    datamodule = hydra.utils.instantiate(cfg.data, encoder=encoder)
    keys = {split: config_key(datamodule.split_config(split)) for split in ("train", "val", "test", "long")}
    assert keys == RECORD["cache_keys"][experiment]
