"""Crash safety: kill -9 and resume, SIGTERM, crashes recorded as FAILED, determinism."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

from tests import warm
from tests.conftest import REPO
from tests.helpers import EPOCH_SLEEP, FAULT

# Real processes, real signals.
pytestmark = pytest.mark.slow

EPOCHS = 5


def _args(tmp: Path, run_dir: str, experiment: str, *extra: str) -> list[str]:
    return [
        sys.executable,
        "train.py",
        "data.n_train=240",
        "data.n_val=40",
        "data.n_test=20",
        "data.n_long=10",
        f"trainer.max_epochs={EPOCHS}",
        "threads=1",
        "callbacks.progress_bar=null",
        f"hydra.run.dir={tmp / run_dir}",
        f"paths.mlruns_dir={tmp / 'mlruns'}",
        f"paths.cache_dir={tmp / 'cache'}",
        f"paths.resume_search_dirs=[{tmp}]",
        f"logger.experiment_name={experiment}",
        *extra,
    ]


def _wait_for_checkpoint(proc, ckpt: Path, min_epoch: int, timeout: float = 240) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        assert proc.poll() is None, "training ended before it could be interrupted"
        if ckpt.is_file():
            try:
                if torch.load(ckpt, map_location="cpu", weights_only=True)["epoch"] >= min_epoch:
                    return
            except Exception:
                pass
        time.sleep(0.02)
    raise AssertionError("no checkpoint appeared in time")


def _histories(client, run_id):
    keys = sorted(client.get_run(run_id).data.metrics)
    return {
        k: [(m.step, m.value) for m in sorted(client.get_metric_history(run_id, k), key=lambda m: m.step)] for k in keys
    }


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_kill_9_then_resume_continues_the_same_run_exactly(tmp_path):
    """The resumed run's metrics equal a straight run's, and its fit time counts the part before the kill."""
    slow = {**os.environ, EPOCH_SLEEP: "1.0"}  # three epochs of at least a second each before the kill
    proc = warm.Popen(
        _args(tmp_path, "run1", "k", FAULT), cwd=REPO, env=slow, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    _wait_for_checkpoint(proc, tmp_path / "run1" / "checkpoints" / "last.ckpt", min_epoch=2)
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait() == -signal.SIGKILL

    resumed = warm.run(_args(tmp_path, "run2", "k", FAULT, "resume=true"), cwd=REPO, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    straight = warm.run(_args(tmp_path, "run3", "k_ref"), cwd=REPO, capture_output=True, text=True)
    assert straight.returncode == 0, straight.stderr[-2000:]

    client = MlflowClient(f"sqlite:///{tmp_path}/mlruns/mlflow.db")
    (run,) = client.search_runs([client.get_experiment_by_name("k").experiment_id])
    (ref,) = client.search_runs([client.get_experiment_by_name("k_ref").experiment_id])
    assert run.info.status == "FINISHED"
    got, want = _histories(client, run.info.run_id), _histories(client, ref.info.run_id)
    for key in ("train/loss", "val/action_acc", "val/arg_acc", "train/action_acc"):
        assert [s for s, _ in got[key]] == list(range(EPOCHS)), f"{key}: each epoch exactly once"
        assert got[key] == want[key], key
    for key in ("test/action_acc", "long/action_acc", "test/seq_acc"):
        assert got[key][-1][1] == want[key][-1][1]
    assert run.data.metrics["time/fit_seconds"] >= 3.0, "the three slept epochs before the kill count"


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_sigterm_marks_the_run_killed_and_leaves_a_usable_checkpoint(tmp_path):
    from src.policies.lstm import Planner

    proc = warm.Popen(
        _args(tmp_path, "run", "t", "trainer.max_epochs=50"),
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    _wait_for_checkpoint(proc, last, min_epoch=0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0, "an interrupted run does not exit as success"
    client = MlflowClient(f"sqlite:///{tmp_path}/mlruns/mlflow.db")
    (run,) = client.search_runs([client.get_experiment_by_name("t").experiment_id])
    assert run.info.status == "KILLED", err[-2000:]
    Planner.from_checkpoint(last).act({"cube_a": (0, 0), "cube_b": (1, 1), "gripper_full": False, "temp": (2, 2)})


@pytest.mark.usefixtures("seeded_store")
def test_crash_is_failed_with_traceback_and_nonzero_exit(tmp_path):
    proc = warm.run(
        _args(tmp_path, "run", "c", "+model.optimizer.betas=[2.0,0.9]", "trainer.max_epochs=1"),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode != 0
    client = MlflowClient(f"sqlite:///{tmp_path}/mlruns/mlflow.db")
    (run,) = client.search_runs([client.get_experiment_by_name("c").experiment_id])
    assert run.info.status == "FAILED"
    text = Path(client.download_artifacts(run.info.run_id, "traceback.txt", str(tmp_path))).read_text()
    assert "Invalid beta parameter" in text


def test_resume_without_an_unfinished_run_is_a_clear_error(tmp_path):
    proc = warm.run(_args(tmp_path, "run", "r", "resume=true"), cwd=REPO, capture_output=True, text=True)
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "resume=true" in lines[0], proc.stderr
