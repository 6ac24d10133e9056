"""Resume: a killed run continues into the same MLflow run to the metrics of an uninterrupted one, and the rules
that pick the run (`src.training.resume`, `src.tracking.run_dirs`) on synthetic run directories."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from omegaconf import open_dict

from src.config.errors import ConfigError
from src.tracking.run_dirs import RUN_FILE, RunDirLock, mark_killed_if_orphaned, mark_orphans_killed, write_run_file
from src.training.resume import (
    check_checkpoint_run,
    find_resumable,
    keyed_config,
    requeued_checkpoint,
    resume_target,
    run_key,
)
from tests.helpers import (
    EPOCH_SLEEP,
    FAULT,
    REPO,
    STALL_TEST,
    TRAIN_EPOCHS,
    compose_train,
    mlflow_runs,
    one_line_error,
    train_args,
    train_in_process,
    wait_for_checkpoint,
    wait_until,
)


def _client(tmp: Path) -> MlflowClient:
    return MlflowClient(f"sqlite:///{tmp}/mlruns/mlflow.db")


def _histories(client, run_id):
    keys = sorted(client.get_run(run_id).data.metrics)
    return {
        k: [(m.step, m.value) for m in sorted(client.get_metric_history(run_id, k), key=lambda m: m.step)] for k in keys
    }


# ---- end to end: a real process killed, the resume in this one -----------------------------------------------


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_kill_9_then_resume_continues_the_same_run_exactly(tmp_path):
    """The resumed run's metrics equal a straight run's, and its fit time counts the part before the kill."""
    slow = {**os.environ, EPOCH_SLEEP: "1.0"}  # three epochs of at least a second each before the kill
    proc = subprocess.Popen(
        train_args(tmp_path, "run1", "k", FAULT),
        cwd=REPO,
        env=slow,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    wait_for_checkpoint(proc, tmp_path / "run1" / "checkpoints" / "last.ckpt", min_epoch=2)
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait() == -signal.SIGKILL

    train_in_process(tmp_path, "run2", "k", FAULT, "resume=true")
    train_in_process(tmp_path, "run3", "k_ref")

    client = _client(tmp_path)
    (run,) = mlflow_runs(tmp_path, "k")
    (ref,) = mlflow_runs(tmp_path, "k_ref")
    assert run.info.status == "FINISHED"
    got, want = _histories(client, run.info.run_id), _histories(client, ref.info.run_id)
    for key in ("train/loss", "val/action_acc", "val/arg_acc", "train/action_acc"):
        assert [s for s, _ in got[key]] == list(range(TRAIN_EPOCHS)), f"{key}: each epoch exactly once"
        assert got[key] == want[key], key
    for key in ("test/action_acc", "long/action_acc", "test/seq_acc"):
        assert got[key][-1][1] == want[key][-1][1]
    assert run.data.metrics["time/fit_seconds"] >= 3.0, "the three slept epochs before the kill count"


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
@pytest.mark.usefixtures("seeded_store")
def test_a_kill_in_the_test_phase_leaves_a_run_resume_completes(tmp_path, sig):
    """Killed while testing the best checkpoint, a run is not FINISHED (KILLED after a SIGTERM); resume=true runs
    only the test and the upload, and returns the run's val metrics with the test's."""
    marker = tmp_path / "testing"
    env = {**os.environ, STALL_TEST: str(marker)}
    proc = subprocess.Popen(
        train_args(tmp_path, "run1", "tp", FAULT),
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_until(marker.exists, proc, "the test phase", 240)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == (-signal.SIGKILL if sig == signal.SIGKILL else 128 + signal.SIGTERM), err[-2000:]
    (run,) = mlflow_runs(tmp_path, "tp")
    assert run.info.status != "FINISHED", "a run is FINISHED only once its test metrics and checkpoint are in"
    if sig == signal.SIGTERM:  # outside fit too, SIGTERM is a kill the run records, not a failure
        assert run.info.status == "KILLED"
    assert not any(k.startswith(("test/", "long/")) for k in run.data.metrics)

    metrics = train_in_process(tmp_path, "run2", "tp", FAULT, "resume=true")
    assert "val/action_acc" in metrics and "test/action_acc" in metrics, "the returned metrics keep val"
    (run,) = mlflow_runs(tmp_path, "tp")
    assert run.info.status == "FINISHED"
    assert {"test/action_acc", "long/action_acc", "time/fit_seconds"} <= set(run.data.metrics)
    assert "checkpoints" in {a.path for a in _client(tmp_path).list_artifacts(run.info.run_id)}
    history = _client(tmp_path).get_metric_history(run.info.run_id, "val/action_acc")
    assert sorted(m.step for m in history) == list(range(TRAIN_EPOCHS)), "no epoch was trained twice"


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_two_resumes_at_once_never_share_a_run(tmp_path):
    proc = subprocess.Popen(
        train_args(tmp_path, "run1", "two"), cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    wait_for_checkpoint(proc, tmp_path / "run1" / "checkpoints" / "last.ckpt", min_epoch=1)
    proc.kill()
    proc.wait()
    env = {**os.environ, EPOCH_SLEEP: "0.5"}  # keeps the first resume busy while the second starts
    resumes = [
        subprocess.Popen(
            train_args(tmp_path, f"r{i}", "two", "resume=true"),
            cwd=REPO,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    errs = [p.communicate(timeout=300)[1] for p in resumes]
    codes = sorted(p.returncode for p in resumes)
    assert codes == [0, 2], errs
    assert "in use by another train.py" in errs[[p.returncode for p in resumes].index(2)]
    (run,) = mlflow_runs(tmp_path, "two")
    steps = [m.step for m in _client(tmp_path).get_metric_history(run.info.run_id, "val/action_acc")]
    assert sorted(steps) == list(range(TRAIN_EPOCHS)), "each epoch logged once"


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_ckpt_path_of_another_config_or_a_finished_run_is_refused(tmp_path):
    train_in_process(tmp_path, "run1", "ck", "trainer.max_epochs=2")
    last = tmp_path / "run1" / "checkpoints" / "last.ckpt"
    run_json = (tmp_path / "run1" / RUN_FILE).read_text()
    (before,) = mlflow_runs(tmp_path, "ck")
    # What train.py checks, in-process for two of them; the third through the command line (one line, exit 2).
    for extra, words in (
        (["model.net.hidden_size=32"], "model.net.hidden_size"),
        (["data.n_train=300"], "data.n_train"),
    ):
        with pytest.raises(ConfigError, match=words):
            train_in_process(tmp_path, "run2", "ck", "trainer.max_epochs=2", *extra, f"ckpt_path={last}")
    args = train_args(tmp_path, "run2", "ck", "trainer.max_epochs=2", f"ckpt_path={last}")
    line = one_line_error(subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=300))
    assert "FINISHED" in line
    (after,) = mlflow_runs(tmp_path, "ck")
    assert after.info.status == "FINISHED" and after.data.tags == before.data.tags
    assert after.data.params == before.data.params
    assert (tmp_path / "run1" / RUN_FILE).read_text() == run_json


def test_resume_without_an_unfinished_run_is_a_clear_error(tmp_path):
    proc = subprocess.run(train_args(tmp_path, "run", "r", "resume=true"), cwd=REPO, capture_output=True, text=True)
    assert "resume=true" in one_line_error(proc)


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_a_run_killed_before_its_first_epoch_is_marked_killed_later(tmp_path):
    """A run whose process was killed before its first epoch is left RUNNING; the next train.py that starts finds
    it, with no process holding its directory, and marks it KILLED."""
    env = {**os.environ, EPOCH_SLEEP: "30"}
    proc = subprocess.Popen(
        train_args(tmp_path, "run1", "orphan", FAULT),
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    wait_until((tmp_path / "run1" / RUN_FILE).exists, proc, "run.json", 240)
    proc.kill()
    proc.wait()
    (run,) = mlflow_runs(tmp_path, "orphan")
    assert run.info.status == "RUNNING"
    train_in_process(tmp_path, "run2", "orphan", "trainer.max_epochs=1")
    statuses = {r.info.run_id: r.info.status for r in mlflow_runs(tmp_path, "orphan")}
    assert statuses[run.info.run_id] == "KILLED"


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_a_run_killed_before_its_first_checkpoint_resumes_from_the_start(tmp_path):
    env = {**os.environ, EPOCH_SLEEP: "30"}
    proc = subprocess.Popen(
        train_args(tmp_path, "run1", "early", FAULT), cwd=REPO, env=env, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )  # fmt: skip
    wait_until((tmp_path / "run1" / RUN_FILE).exists, proc, "run.json", 240)
    proc.kill()
    proc.wait()
    assert not (tmp_path / "run1" / "checkpoints" / "last.ckpt").exists()
    (run,) = mlflow_runs(tmp_path, "early")
    metrics = train_in_process(tmp_path, "run2", "early", FAULT, "resume=true")
    (after,) = mlflow_runs(tmp_path, "early")
    assert metrics["run_id"] == run.info.run_id == after.info.run_id and after.info.status == "FINISHED"
    assert (tmp_path / "run1" / "checkpoints" / "best.ckpt").is_file(), "in its own directory"
    history = MlflowClient(f"sqlite:///{tmp_path}/mlruns/mlflow.db").get_metric_history(run.info.run_id, "val/loss")
    assert [m.step for m in history] == list(range(TRAIN_EPOCHS)), "every epoch once, from the first"


# ---- the rules, on synthetic run directories ------------------------------------------------------------------


def _cfg(tmp_path: Path, *overrides: str):
    return compose_train(["debug=tiny", *overrides], tmp_path)


def _run_dir(tmp_path: Path, name: str, cfg, status: str | None = "RUNNING", ckpt: bool = True, **info) -> Path:
    """A run directory as train.py leaves one: run.json for ``cfg`` (its run key), an MLflow run in ``status``
    (None: no run) and, with ``ckpt``, a last.ckpt."""
    run_dir = tmp_path / "runs" / name
    (run_dir / "checkpoints").mkdir(parents=True)
    run_id = None
    if status is not None:
        client = MlflowClient(cfg.logger.tracking_uri)
        exp = client.get_experiment_by_name("resume-rules") or client.get_experiment(
            client.create_experiment("resume-rules")
        )
        run_id = client.create_run(exp.experiment_id).info.run_id
        if status != "RUNNING":
            client.set_terminated(run_id, status)
    record = {"run_key": run_key(cfg), "config": keyed_config(cfg), "mlflow_run_id": run_id}
    write_run_file(run_dir, {**record, "tracking_uri": cfg.logger.tracking_uri, **info})
    if ckpt:
        (run_dir / "checkpoints" / "last.ckpt").write_bytes(b"a checkpoint")
    return run_dir


def _age(run_dir: Path, seconds: float) -> None:
    """run.json made ``seconds`` older, as a run started earlier would have it."""
    path = run_dir / RUN_FILE
    t = path.stat().st_mtime - seconds
    os.utime(path, (t, t))


@pytest.mark.usefixtures("seeded_store")
def test_resume_takes_the_newest_unfinished_run_of_the_same_config(tmp_path):
    cfg = _cfg(tmp_path)
    older = _run_dir(tmp_path, "older", cfg)
    _age(older, 100)
    newest = _run_dir(tmp_path, "newest", cfg)
    _age(newest, 10)
    assert find_resumable(cfg, run_key(cfg)) == newest / "checkpoints" / "last.ckpt"
    # Newer than both, but each unusable: finished, of another config, failed with no checkpoint, of another store.
    _run_dir(tmp_path, "finished", cfg, status="FINISHED")
    _run_dir(tmp_path, "other-config", _cfg(tmp_path, "seed=1"))
    _run_dir(tmp_path, "no-ckpt", cfg, status="FAILED", ckpt=False)
    _run_dir(tmp_path, "other-store", cfg, status=None, tracking_uri="sqlite:////elsewhere/mlflow.db")
    (tmp_path / "runs" / "damaged" / "checkpoints").mkdir(parents=True)
    (tmp_path / "runs" / "damaged" / RUN_FILE).write_text("{not json")
    (tmp_path / "runs" / "damaged" / "checkpoints" / "last.ckpt").write_bytes(b"x")
    assert find_resumable(cfg, run_key(cfg)) == newest / "checkpoints" / "last.ckpt"
    # A run killed before its first checkpoint goes on from the start: the path its last.ckpt will have.
    early = _run_dir(tmp_path, "killed-early", cfg, status="KILLED", ckpt=False)
    assert find_resumable(cfg, run_key(cfg)) == early / "checkpoints" / "last.ckpt"


@pytest.mark.usefixtures("seeded_store")
def test_resume_with_nothing_to_continue_names_where_it_looked(tmp_path):
    cfg = _cfg(tmp_path)
    _run_dir(tmp_path, "finished", cfg, status="FINISHED")
    with pytest.raises(ConfigError, match=r"resume=true: no unfinished run with this config under \[") as refused:
        find_resumable(cfg, run_key(cfg))
    assert str(tmp_path) in str(refused.value) and "\n" not in str(refused.value)


@pytest.mark.usefixtures("seeded_store")
def test_orphans_are_marked_killed_and_live_runs_are_left_alone(tmp_path):
    """A RUNNING run whose directory no process has locked is an orphan (its process died): it is marked KILLED.
    One whose directory a live process holds, and a finished one, keep their status."""
    cfg = _cfg(tmp_path)
    orphan, live, done = (_run_dir(tmp_path, name, cfg, status=s) for name, s in
                          (("orphan", "RUNNING"), ("live", "RUNNING"), ("done", "FINISHED")))  # fmt: skip
    lock = RunDirLock(live)
    assert lock.acquire() and lock.owner() == str(os.getpid())
    try:
        assert not RunDirLock(live).acquire(), "a second holder of one run directory is refused"
        marked = mark_orphans_killed(cfg)
    finally:
        lock.release()
    client = MlflowClient(cfg.logger.tracking_uri)
    status = {d.name: client.get_run(json.loads((d / RUN_FILE).read_text())["mlflow_run_id"]).info.status
              for d in (orphan, live, done)}  # fmt: skip
    assert status == {"orphan": "KILLED", "live": "RUNNING", "done": "FINISHED"}
    assert len(marked) == 1
    assert mark_killed_if_orphaned(cfg, live) is not None, "released, the live run is an orphan too"


@pytest.mark.usefixtures("seeded_store")
def test_ckpt_path_is_checked_against_its_run_directory(tmp_path):
    cfg = _cfg(tmp_path)
    stray = tmp_path / "stray.ckpt"
    stray.write_bytes(b"x")
    with pytest.raises(ConfigError, match="not in a train.py run directory"):
        check_checkpoint_run(stray, cfg)
    other = _run_dir(tmp_path, "other", _cfg(tmp_path, "data.n_train=5", "model.net.hidden_size=7"))
    with pytest.raises(ConfigError, match=r"another config \(differs in data\.n_train, model\.net\.hidden_size\)"):
        check_checkpoint_run(other / "checkpoints" / "last.ckpt", cfg)
    done = _run_dir(tmp_path, "done", cfg, status="FINISHED")
    with pytest.raises(ConfigError, match="FINISHED; a finished run is never modified"):
        check_checkpoint_run(done / "checkpoints" / "last.ckpt", cfg)
    elsewhere = _run_dir(tmp_path, "elsewhere", cfg, status=None, tracking_uri="sqlite:////elsewhere/mlflow.db")
    with pytest.raises(ConfigError, match="belongs to a run in the MLflow store sqlite:////elsewhere"):
        check_checkpoint_run(elsewhere / "checkpoints" / "last.ckpt", cfg)
    ok = _run_dir(tmp_path, "ok", cfg)
    check_checkpoint_run(ok / "checkpoints" / "last.ckpt", cfg)


@pytest.mark.usefixtures("seeded_store")
def test_a_requeued_slurm_job_goes_on_from_its_own_last_checkpoint(tmp_path, monkeypatch):
    cfg = _cfg(tmp_path)
    run_dir = _run_dir(tmp_path, "job", cfg)
    with open_dict(cfg):
        cfg.paths.output_dir = str(run_dir)
    monkeypatch.delenv("SLURM_RESTART_COUNT", raising=False)
    assert requeued_checkpoint(cfg) is None, "a first start"
    monkeypatch.setenv("SLURM_RESTART_COUNT", "1")
    assert requeued_checkpoint(cfg) == run_dir / "checkpoints" / "last.ckpt"
    ckpt, run_id = resume_target(cfg, lambda path: None)
    assert ckpt == run_dir / "checkpoints" / "last.ckpt" and cfg.ckpt_path == str(ckpt)
    assert run_id == json.loads((run_dir / RUN_FILE).read_text())["mlflow_run_id"]
    with open_dict(cfg):
        cfg.paths.output_dir = str(tmp_path / "fresh")
        cfg.ckpt_path = None
    assert requeued_checkpoint(cfg) is None, "a requeued job that never started its run starts afresh"
    early = _run_dir(tmp_path, "early", cfg, ckpt=False)
    with open_dict(cfg):
        cfg.paths.output_dir = str(early)
    ckpt, run_id = resume_target(cfg, lambda path: pytest.fail("no checkpoint to check"))
    assert ckpt == early / "checkpoints" / "last.ckpt" and not ckpt.exists(), "killed before its first checkpoint"
    assert run_id == json.loads((early / RUN_FILE).read_text())["mlflow_run_id"], "it goes on in its own run"


def test_the_run_key_ignores_paths_threads_and_tracking_names(tmp_path):
    base = run_key(_cfg(tmp_path))
    assert run_key(_cfg(tmp_path / "elsewhere")) == base, "output, cache and store paths"
    assert run_key(_cfg(tmp_path, "logger.run_name=x", "threads=2", "resume=true")) == base
    assert run_key(_cfg(tmp_path, "callbacks.progress_bar=null")) == base
    assert run_key(_cfg(tmp_path, "seed=1")) != base and run_key(_cfg(tmp_path, "data.n_train=7")) != base


@pytest.mark.usefixtures("seeded_store")
def test_a_run_killed_while_logging_its_model_ends_with_one_model(tmp_path, tiny_overrides):
    """The kill lands inside the model's logging: a logged model exists that the run's tag never named. resume=true
    removes it and logs the model once."""
    from dataclasses import replace

    from src.training.model_kinds import PLANNER
    from src.training.run import run_training

    def killed_while_logging(cfg, run_id, best, metrics):
        client = MlflowClient(cfg.logger.tracking_uri)
        client.create_logged_model(client.get_run(run_id).info.experiment_id, name="planner", source_run_id=run_id)
        raise KeyboardInterrupt("killed while logging the model")

    cfg = compose_train([*tiny_overrides, "logger.experiment_name=model-kill"], tmp_path)
    with pytest.raises(KeyboardInterrupt):
        run_training(cfg, replace(PLANNER, log_model=killed_while_logging))
    client = _client(tmp_path)
    (run,) = client.search_runs([client.get_experiment_by_name("model-kill").experiment_id])
    assert run.info.status == "KILLED"
    resumed = run_training(
        compose_train([*tiny_overrides, "logger.experiment_name=model-kill", "resume=true"], tmp_path)
    )
    assert resumed["run_id"] == run.info.run_id
    models = client.search_logged_models([run.info.experiment_id], filter_string=f"source_run_id = '{run.info.run_id}'")
    assert [(m.name, m.status.name) for m in models] == [("planner", "READY")]
    assert client.get_run(run.info.run_id).data.tags["planner_model"] == f"models:/{models[0].model_id}"
