"""The dataset cache: reused by a second run, rebuilt when damaged, refused when its labels were edited or a
directory stands where a file belongs, and written with the umask's mode."""

from __future__ import annotations

import os
import stat
import subprocess
import sys

import pytest
import torch

from tests.helpers import REPO, compose_train, one_line_error


def test_second_run_reuses_the_dataset_cache_and_rebuilds_a_damaged_one(tmp_path, tiny_overrides):
    from src.data.datamodule import ExpertDataModule
    from src.data.encoding import DiscreteEncoder

    def dm():
        return ExpertDataModule(DiscreteEncoder(10), n_train=8, n_val=4, n_test=4, n_long=2, cache_dir=str(tmp_path))

    first = dm()
    first.setup()
    assert set(first.cache_status.values()) == {"built"}
    second = dm()
    second.setup()
    assert set(second.cache_status.values()) == {"hit"}
    assert torch.equal(first.splits["train"].obs, second.splits["train"].obs)
    victim = sorted(tmp_path.glob("*.npz"))[0]
    victim.write_bytes(victim.read_bytes()[:-20] + b"x" * 20)
    third = dm()
    third.setup()
    assert "rebuilt" in third.cache_status.values()
    assert torch.equal(first.splits["train"].obs, third.splits["train"].obs)


def test_a_directory_where_a_cache_file_belongs_is_one_line(tmp_path):
    from src.config.errors import ConfigError
    from src.data.datamodule import ExpertDataModule
    from src.data.encoding import DiscreteEncoder

    def dm():
        return ExpertDataModule(DiscreteEncoder(10), n_train=8, n_val=4, n_test=4, n_long=2, cache_dir=str(tmp_path))

    dm().setup()
    victim = sorted(tmp_path.glob("*.npz"))[0]
    victim.unlink()
    victim.mkdir()
    (victim / "a user's file").write_text("kept")
    with pytest.raises(ConfigError, match=rf"{victim.name} there is a directory") as info:
        dm().setup()
    assert "\n" not in str(info.value) and (victim / "a user's file").read_text() == "kept"


@pytest.mark.slow
@pytest.mark.parametrize("label,value,through", [("action", 4, "train.py"), ("action", 7, "run_training"),
                                                 ("place", 10, "run_training")])  # fmt: skip
def test_a_cache_with_out_of_range_labels_is_refused_with_no_run(tmp_path, label, value, through):
    """Labels edited in the cache, its SHA-256 recomputed: train.py says which file and what, exits 2, logs no run.
    One case goes through the command line; the others through what it runs (`run_training`), which raises the
    `ConfigError` that train.py prints as that line."""
    import hashlib
    import json

    import numpy as np

    args = [sys.executable, "train.py", "debug=tiny", "data.n_train=8", "data.n_val=4", "data.n_test=4", "data.n_long=2",
            f"paths.cache_dir={tmp_path}/cache", f"paths.mlruns_dir={tmp_path}/mlruns", f"hydra.run.dir={tmp_path}/o"]  # fmt: skip
    from src.data.cache import config_key
    from src.training.builder import build

    _, dm, _ = build(compose_train(["debug=tiny", "data.n_train=8", "data.n_val=4", "data.n_test=4", "data.n_long=2"],
                                   tmp_path))  # fmt: skip
    dm.setup()  # builds the cache train.py will read

    npz = tmp_path / "cache" / f"{config_key(dm.split_config('train'))}.npz"
    with np.load(npz) as f:
        arrays = {k: f[k].copy() for k in f.files}
    if label == "action":
        arrays["action"][0, 1] = value
    else:
        from src.task.world import PLACE

        row, step = np.argwhere(arrays["action"] == PLACE)[0]
        arrays["place"][row, step, 0] = value
    with npz.open("wb") as f:
        np.savez(f, **arrays)
    meta_path = npz.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    meta["sha256"] = hashlib.sha256(npz.read_bytes()).hexdigest()
    meta_path.write_text(json.dumps(meta))

    if through == "train.py":
        message = one_line_error(subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=300))
    else:
        from src.config.errors import ConfigError
        from src.training.run import run_training

        cfg = compose_train(["debug=tiny", "data.n_train=8", "data.n_val=4", "data.n_test=4", "data.n_long=2"],
                            tmp_path)  # fmt: skip
        with pytest.raises(ConfigError) as refused:
            run_training(cfg)
        message = str(refused.value)
        assert "\n" not in message
    assert str(npz) in message and f"include {value}" in message and "must be in" in message, message
    assert not (tmp_path / "mlruns").exists(), "no MLflow store or run is created"


def test_cache_files_take_the_umask_not_0600(tmp_path):
    from src.data.cache import load_or_build

    old = os.umask(0o002)
    try:
        load_or_build(tmp_path, {"k": 1}, lambda: {"a": __import__("numpy").zeros(3)})
    finally:
        os.umask(old)
    modes = {p.suffix: stat.S_IMODE(p.stat().st_mode) for p in tmp_path.iterdir()}
    assert modes == {".npz": 0o664, ".json": 0o664}
