"""Shared fixtures: the real Hydra config, composed and shrunk to run in seconds."""

from __future__ import annotations

import os

# Offscreen rendering (the camera observer's tests render in-process): MuJoCo picks its GL backend at import.
os.environ.setdefault("MUJOCO_GL", "egl")

import functools
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from src.config.resolvers import register_resolvers
from tests.helpers import TINY_PERMUTE, compose_train

register_resolvers()

# The suite runs as from a clean shell, whatever the user's sets (tests/test_train.py checks that a training run itself
# ignores MLflow's variables). Inside a SLURM job, Lightning would take the job's SLURM_* for the tests' own
# processes (two DDP ranks, both rank 0); MLflow's variables would point the tests' servers at the user's artifact
# store or registry; a proxy without 127.0.0.1 in NO_PROXY would carry the tests' traffic to their local servers.
for _key in [k for k in os.environ if k.startswith(("SLURM_", "MLFLOW_")) and k != "SLURM_CONF"]:
    del os.environ[_key]
for _key in ("NO_PROXY", "no_proxy"):
    _hosts = [h.strip() for h in os.environ.get(_key, "").split(",") if h.strip()]
    os.environ[_key] = ",".join(dict.fromkeys([*_hosts, "127.0.0.1", "localhost"]))

# Makes one offscreen GL context the way the arm's renderers do (robosuite picks the backend from MUJOCO_GL).
_GL_PROBE = """
from robosuite.utils.binding_utils import MjRenderContextOffscreen, MjSim
try:
    MjRenderContextOffscreen(MjSim.from_xml_string("<mujoco/>"), device_id=-1)
except Exception as e:
    print(f"{type(e).__name__}: {e}")
    raise SystemExit(1)
"""


@functools.cache
def offscreen_gl_error() -> str | None:
    """Why this machine cannot make an offscreen GL context (None where it can), asked of a fresh process once per
    test worker: a failed EGL or OSMesa start can leave the process that tried in a bad state."""
    proc = subprocess.run([sys.executable, "-c", _GL_PROBE], capture_output=True, text=True, timeout=120)
    return None if proc.returncode == 0 else (proc.stdout.strip() or f"exit status {proc.returncode}")


def pytest_runtest_setup(item):
    if item.get_closest_marker("renders") is None or (error := offscreen_gl_error()) is None:
        return
    message = (f"no offscreen rendering (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {error}; install libegl1 "
               "libegl-mesa0 libgl1-mesa-dri (MUJOCO_GL=egl) or libosmesa6 (MUJOCO_GL=osmesa), as README says")  # fmt: skip
    if os.environ.get("SWAP_TEST_RENDERING"):
        pytest.fail(message)
    pytest.skip(message)


@pytest.fixture(scope="session")
def store_template(tmp_path_factory) -> Path:
    """An empty MLflow sqlite store, made once per test worker as train.py makes one (`ensure_sqlite_store`)."""
    from src.tracking.store import ensure_sqlite_store

    path = tmp_path_factory.mktemp("store_template") / "mlflow.db"
    ensure_sqlite_store(path)
    return path


@pytest.fixture(scope="session")
def seed_store(store_template):
    """``seed_store(mlruns_dir)`` puts a copy of `store_template` at ``mlruns_dir/mlflow.db``, for tests whose
    subject is not a brand-new store: creating MLflow's tables takes about 0.9 s of CPU in every process that finds no
    store. The tests of a brand-new store do not use it."""

    def seed(mlruns_dir: Path) -> Path:
        path = mlruns_dir / "mlflow.db"
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(store_template, path)
        return path

    return seed


@pytest.fixture
def seeded_store(seed_store, tmp_path) -> Path:
    """``tmp_path/mlruns/mlflow.db``, a copy of `store_template` (`seed_store`)."""
    return seed_store(tmp_path / "mlruns")


@pytest.fixture
def tiny_overrides() -> list[str]:
    return ["debug=tiny", "data.n_train=24", "data.n_val=12", "data.n_test=12", "data.n_long=6"]


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """A real checkpoint from a 2-epoch train.py run (tiny data), shared by the planner tests."""
    from src.training.run import run_training

    tmp = tmp_path_factory.mktemp("tiny_ckpt")
    cfg = compose_train(["debug=tiny", "~logger", "test=false"], tmp)
    run_training(cfg)
    return tmp / "out" / "checkpoints" / "best.ckpt"


@pytest.fixture(scope="session")
def tiny_permute_checkpoint(tmp_path_factory) -> Path:
    """A real checkpoint of a permute task from a 2-epoch train.py run (tiny data), shared by the N-cube tests."""
    from src.training.run import run_training

    tmp = tmp_path_factory.mktemp("tiny_permute")
    run_training(compose_train([*TINY_PERMUTE, "logger.system_metrics=false", "test=false"], tmp))
    return tmp / "out" / "checkpoints" / "best.ckpt"


def pytest_collection_modifyitems(config, items):
    """The slow tests first, in collection order, and the quick ones after them: two test workers then end
    together instead of one finishing a long test alone."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
