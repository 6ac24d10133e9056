"""Multirun on every launcher: one MLflow run per job in a shared sqlite store, failures isolated."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mlflow.tracking import MlflowClient

from tests.conftest import REPO

# Real sweeps of train.py.
pytestmark = pytest.mark.slow

TINY = [
    "debug=tiny",
    "data.n_train=16",
    "data.n_val=8",
    "data.n_test=8",
    "data.n_long=4",
    "trainer.max_epochs=1",
    "threads=1",
    "test=false",
]


def _multirun(tmp: Path, experiment: str, *overrides: str, timeout=900) -> subprocess.CompletedProcess:
    args = [
        sys.executable,
        "train.py",
        "-m",
        *overrides,
        *TINY,
        f"logger.experiment_name={experiment}",
        f"paths.mlruns_dir={tmp / 'mlruns'}",
        f"paths.cache_dir={tmp / 'cache'}",
        f"hydra.sweep.dir={tmp / 'sweep'}",
    ]
    return subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=timeout)


def _runs(tmp: Path, experiment: str):
    client = MlflowClient(f"sqlite:///{tmp}/mlruns/mlflow.db")
    return client.search_runs([client.get_experiment_by_name(experiment).experiment_id])


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_failure_sweep_on_joblib_records_one_run_per_job_and_a_failing_job_fails_alone(tmp_path):
    """The failure_sweep preset's five values, crossed with an eps that fails at run time (eps=-1 passes the
    config checks and fails in torch.optim.Adam): ten jobs on two joblib workers, one run each, the five failing
    jobs FAILED, the others FINISHED, and a nonzero exit."""
    proc = _multirun(
        tmp_path,
        "fs",
        "experiment=failure_sweep",
        "model.optimizer.eps=1e-8,-1.0",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
    )
    assert proc.returncode != 0, "a failed job is reported, not swallowed"
    runs = _runs(tmp_path, "fs")
    status = {
        (float(r.data.params["data/failure_p"]), float(r.data.params["model/optimizer/eps"])): r.info.status
        for r in runs
    }
    want = {(p, eps): "FINISHED" if eps > 0 else "FAILED" for p in (0.0, 0.1, 0.2, 0.3, 0.5) for eps in (1e-8, -1.0)}
    assert len(runs) == 10 and status == want
    assert len({r.data.tags["sweep_id"] for r in runs}) == 1
    assert sorted(int(r.data.tags["sweep_job"]) for r in runs) == list(range(10))


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_submitit_local_runs_two_jobs(tmp_path):
    proc = _multirun(
        tmp_path, "sl", "data.failure_p=0.1,0.2", "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10"
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = _runs(tmp_path, "sl")
    assert sorted(float(r.data.params["data/failure_p"]) for r in runs) == [0.1, 0.2]
    assert {r.info.status for r in runs} == {"FINISHED"}


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_optuna_search_completes_and_reports_the_best_trial(tmp_path):
    proc = _multirun(tmp_path, "op", "hparams_search=optuna", "hydra.sweeper.n_trials=4")
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = _runs(tmp_path, "op")
    assert len(runs) == 4
    best = yaml.safe_load((tmp_path / "sweep" / "optimization_results.yaml").read_text())
    assert best["best_value"] == pytest.approx(max(r.data.metrics["val/action_acc"] for r in runs))
    assert set(best["best_params"]) == {"model.optimizer.lr", "data.batch_size", "model.net.hidden_size"}
