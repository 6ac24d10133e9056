"""The MLflow store: processes starting at once on a brand-new store are all recorded, and a kill while it is
created leaves it usable."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from mlflow.tracking import MlflowClient

from tests.helpers import REPO, mlflow_runs, train_args, train_in_process

# Real processes on a store none of them made.
pytestmark = pytest.mark.slow


def test_three_processes_on_a_brand_new_store_are_all_recorded(tmp_path):
    procs = [
        subprocess.Popen(
            train_args(tmp_path, f"run{i}", "fresh", "trainer.max_epochs=1", "data.n_train=24"),
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(3)
    ]
    errors = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], [e[-1500:] for e in errors]
    assert len(mlflow_runs(tmp_path, "fresh")) == 3


def test_a_kill_while_the_store_is_created_leaves_it_usable(tmp_path):
    """kill -9 at several moments of the first-time table setup; the store must work afterwards every time.

    The killed process runs what train.py runs to make its store (`ensure_experiment`), without train.py's
    seconds of imports before it; then a training run, in this process, logs a run into the last store."""
    # With train.py's artifact location (conf/logger/mlflow.yaml): MLflow's default is ./mlruns under the working
    # directory, here the checkout, where a test's artifacts must not land.
    create = "import sys; from src.tracking.store import ensure_experiment; ensure_experiment(sys.argv[1], 'kill-db', sys.argv[2])"
    for i, delay in enumerate((0.3, 0.8, 1.5, 2.5)):
        tmp = tmp_path / str(i)
        db = tmp / "mlruns" / "mlflow.db"
        proc = subprocess.Popen(
            [sys.executable, "-c", create, f"sqlite:///{db}", str(db.parent / "artifacts")],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.time() + 120
        while not (db.exists() or list(db.parent.glob(".mlflow.db.*.tmp"))):
            assert proc.poll() is None and time.time() < deadline
            time.sleep(0.005)
        time.sleep(delay)
        proc.kill()
        proc.wait()
        try:  # the next user of the store, here in the test's process
            MlflowClient(f"sqlite:///{db}").create_experiment("after-kill")
        except Exception as exc:
            raise AssertionError(f"killed {delay} s into store creation: {exc!r}") from exc
    train_in_process(tmp, "run2", "kill-db", "trainer.max_epochs=1")
    assert "FINISHED" in [r.info.status for r in mlflow_runs(tmp, "kill-db")]
