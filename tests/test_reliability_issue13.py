"""The reliability holes a hostile tester found (issue 13): each test here failed on the code before the fix."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from tests import warm
from tests.conftest import REPO, compose_train
from tests.helpers import EPOCH_SLEEP, FAULT, STALL_TEST, wait_until
from tests.test_reliability import _args, _wait_for_checkpoint

# Real processes, real signals.
pytestmark = pytest.mark.slow


def _client(tmp: Path) -> MlflowClient:
    return MlflowClient(f"sqlite:///{tmp}/mlruns/mlflow.db")


def _runs(tmp: Path, experiment: str):
    client = _client(tmp)
    exp = client.get_experiment_by_name(experiment)
    return client.search_runs([exp.experiment_id]) if exp else []


def _wait_for(path: Path, proc, timeout: float = 240) -> None:
    wait_until(path.exists, proc, f"{path}", timeout)


# ---- losing results -------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
@pytest.mark.usefixtures("seeded_store")
def test_a_kill_in_the_test_phase_leaves_a_resumable_run_that_resume_completes(tmp_path, sig):
    marker = tmp_path / "testing"
    env = {**os.environ, STALL_TEST: str(marker)}
    proc = warm.Popen(
        _args(tmp_path, "run1", "tp", FAULT),
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    _wait_for(marker, proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == (-signal.SIGKILL if sig == signal.SIGKILL else 128 + signal.SIGTERM), err[-2000:]
    (run,) = _runs(tmp_path, "tp")
    assert run.info.status != "FINISHED", "a run is FINISHED only once its test metrics and checkpoint are in"
    if sig == signal.SIGTERM:  # outside fit too, SIGTERM is a kill the run records, not a failure
        assert run.info.status == "KILLED"
    assert not any(k.startswith(("test/", "long/")) for k in run.data.metrics)

    resumed = warm.run(
        _args(tmp_path, "run2", "tp", FAULT, "resume=true"), cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    log = resumed.stdout + resumed.stderr
    assert "metrics: " in log and "'val/action_acc'" in log.split("metrics: ")[-1], "the returned metrics keep val"
    (run,) = _runs(tmp_path, "tp")
    assert run.info.status == "FINISHED"
    assert {"test/action_acc", "long/action_acc", "time/fit_seconds"} <= set(run.data.metrics)
    assert "checkpoints" in {a.path for a in _client(tmp_path).list_artifacts(run.info.run_id)}
    history = _client(tmp_path).get_metric_history(run.info.run_id, "val/action_acc")
    assert sorted(m.step for m in history) == list(range(5)), "no epoch was trained twice"


@pytest.mark.slow
def test_three_processes_on_a_brand_new_store_are_all_recorded(tmp_path):
    procs = [
        warm.Popen(
            _args(tmp_path, f"run{i}", "fresh", "trainer.max_epochs=1", "data.n_train=24"),
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(3)
    ]
    errors = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], [e[-1500:] for e in errors]
    assert len(_runs(tmp_path, "fresh")) == 3


@pytest.mark.slow
def test_a_kill_while_the_store_is_created_leaves_it_usable(tmp_path):
    """kill -9 at several moments of the first-time table setup; the store must work afterwards every time.

    The killed process runs what train.py runs to make its store (`ensure_experiment`), without train.py's
    seconds of imports before it; then what train.py runs (`run_training`, in-process) logs a run into the last
    store."""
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
    from src.training.run import run_training

    run_training(compose_train(_args(tmp, "run2", "kill-db", "trainer.max_epochs=1")[2:], tmp))
    assert "FINISHED" in [r.info.status for r in _runs(tmp, "kill-db")]


@pytest.mark.usefixtures("seeded_store")
def test_ckpt_path_of_another_config_or_a_finished_run_is_refused(tmp_path):
    done = warm.run(
        _args(tmp_path, "run1", "ck", "trainer.max_epochs=2"), cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    last = tmp_path / "run1" / "checkpoints" / "last.ckpt"
    run_json = (tmp_path / "run1" / "run.json").read_text()
    (before,) = _runs(tmp_path, "ck")
    # What train.py checks, in-process for two of them; the third through the command line (one line, exit 2).
    import train as entry
    from src.config.errors import ConfigError

    for extra, words in (
        (["model.net.hidden_size=32"], "model.net.hidden_size"),
        (["data.n_train=300"], "data.n_train"),
    ):
        args = _args(tmp_path, "run2", "ck", "trainer.max_epochs=2", *extra, f"ckpt_path={last}")
        with pytest.raises(ConfigError, match=words):
            entry.train(compose_train(args[2:], tmp_path))
    args = _args(tmp_path, "run2", "ck", "trainer.max_epochs=2", f"ckpt_path={last}")
    proc = warm.run(args, cwd=REPO, capture_output=True, text=True, timeout=300)
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "FINISHED" in lines[0], proc.stderr[-2000:]
    (after,) = _runs(tmp_path, "ck")
    assert after.info.status == "FINISHED" and after.data.tags == before.data.tags
    assert after.data.params == before.data.params
    assert (tmp_path / "run1" / "run.json").read_text() == run_json


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_two_resumes_at_once_never_share_a_run(tmp_path):
    proc = warm.Popen(
        _args(tmp_path, "run1", "two", "trainer.max_epochs=5"),
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _wait_for_checkpoint(proc, tmp_path / "run1" / "checkpoints" / "last.ckpt", min_epoch=1)
    proc.kill()
    proc.wait()
    env = {**os.environ, EPOCH_SLEEP: "0.5"}  # keeps the first resume busy while the second starts
    resumes = [
        warm.Popen(
            _args(tmp_path, f"r{i}", "two", "trainer.max_epochs=5", "resume=true"),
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
    (run,) = _runs(tmp_path, "two")
    steps = [m.step for m in _client(tmp_path).get_metric_history(run.info.run_id, "val/action_acc")]
    assert sorted(steps) == list(range(5)), "each epoch logged once"


@pytest.mark.slow
def test_a_sweep_of_a_perfect_policy_keeps_its_results(tiny_checkpoint, tmp_path, monkeypatch, seed_store):
    """A success rate of 1.0 no longer breaks the sweep plot, and a plot that fails loses no numbers."""
    from src.evaluation import report
    from src.evaluation.run import run_evaluation
    from src.evaluation.summary import wilson_interval
    from tests.test_evaluate import compose_eval

    assert wilson_interval(300, 300)[1] == 1.0 and wilson_interval(0, 300)[0] == 0.0
    overrides = [
        f"checkpoint={tiny_checkpoint}",
        "eval.episodes=20",
        "eval.baselines=[expert]",
        "eval.sweep.failure_p=[0.0,0.3]",
        "eval.sweep.episodes=100",
        "eval.max_steps=30",
    ]
    for name in ("a", "b"):
        seed_store(tmp_path / name / "mlruns")
    results = run_evaluation(compose_eval(overrides, tmp_path / "a"))
    assert results["sweeps"]["failure_p"]["expert"][0]["success_rate"] == 1.0
    assert (tmp_path / "a" / "out" / "sweep_failure_p.png").exists()

    def broken_plot(*args, **kwargs):
        raise RuntimeError("a figure failed")

    monkeypatch.setattr(report, "plot_sweep", broken_plot)
    cfg = compose_eval(overrides, tmp_path / "b")
    with pytest.raises(RuntimeError, match="a figure failed"):
        run_evaluation(cfg)
    assert json.loads((tmp_path / "b" / "out" / "summary.json").read_text())["expert"]["success_rate"] == 1.0
    assert (tmp_path / "b" / "out" / "summary.md").exists()
    client = MlflowClient(cfg.logger.tracking_uri)
    (run,) = client.search_runs([client.get_experiment_by_name(cfg.logger.experiment_name).experiment_id])
    assert run.data.metrics["expert/success_rate"] == 1.0
    assert "summary.json" in {a.path for a in client.list_artifacts(run.info.run_id)}


# ---- one line, exit 2 ----------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    "override,key",
    [
        ("env.robot=NoSuchRobot", "env.robot"),
        ("env.cell_size=-1", "env.cell_size"),
        ("env.grid_origin=[2.0,2.0]", "off the table"),
        ("eval.seed=-1", "eval.seed"),
        ("eval.sweep.failure_p=0.1", "eval.sweep.failure_p"),
        ("eval.baselines=expert", "eval.baselines"),
        ("eval.sweep.episodes=0 eval.sweep.failure_p=[0.1]", "eval.sweep.episodes"),
    ],
)
def test_bad_eval_input_with_a_real_checkpoint_fails_with_one_line(override, key, tiny_checkpoint, tmp_path):
    args = [
        sys.executable,
        "evaluate.py",
        f"checkpoint={tiny_checkpoint}",
        *override.split(),
        f"paths.mlruns_dir={tmp_path}/mlruns",
        f"hydra.run.dir={tmp_path}/o",
    ]
    if override.startswith("env."):
        args.insert(2, "env=robosuite")
    proc = warm.run(args, cwd=REPO, capture_output=True, text=True, timeout=300)
    lines = [x for x in proc.stderr.splitlines() if x.strip() and "robosuite" not in x.lower()[:40]]
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert lines[-1].startswith("error: ") and key in lines[-1], proc.stderr[-2000:]
    assert "'e', 'x'" not in lines[-1], "a scalar is not read letter by letter"
    assert not [x for x in proc.stderr.splitlines() if x.startswith("Traceback")]
    assert not (tmp_path / "mlruns").exists()


@pytest.mark.parametrize("content", ["text", "dir"])
def test_a_checkpoint_that_is_text_or_a_directory_fails_with_one_line(content, tmp_path):
    path = tmp_path / "x.ckpt"
    if content == "text":
        path.write_text("hello, not a checkpoint\n")
    else:
        path.mkdir()
    proc = warm.run(
        [
            sys.executable,
            "evaluate.py",
            f"checkpoint={path}",
            f"paths.mlruns_dir={tmp_path}/m",
            f"hydra.run.dir={tmp_path}/o",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: checkpoint="), proc.stderr


# ---- also fix these -------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_a_run_killed_before_its_first_epoch_is_marked_killed_by_the_next_start(tmp_path):
    env = {**os.environ, EPOCH_SLEEP: "30"}
    proc = warm.Popen(
        _args(tmp_path, "run1", "orphan", FAULT),
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _wait_for(tmp_path / "run1" / "run.json", proc)
    proc.kill()
    proc.wait()
    (run,) = _runs(tmp_path, "orphan")
    assert run.info.status == "RUNNING"
    from src.training.run import run_training

    run_training(compose_train(_args(tmp_path, "run2", "orphan", "trainer.max_epochs=1")[2:], tmp_path))  # in-process
    statuses = {r.info.run_id: r.info.status for r in _runs(tmp_path, "orphan")}
    assert statuses[run.info.run_id] == "KILLED"


def test_cache_files_take_the_umask_not_0600(tmp_path):
    from src.data.cache import load_or_build

    old = os.umask(0o002)
    try:
        load_or_build(tmp_path, {"k": 1}, lambda: {"a": __import__("numpy").zeros(3)})
    finally:
        os.umask(old)
    modes = {p.suffix: stat.S_IMODE(p.stat().st_mode) for p in tmp_path.iterdir()}
    assert modes == {".npz": 0o664, ".json": 0o664}


def test_config_checks_name_the_key(tmp_path):
    """Training keys that used to crash after the run existed, now refused up front (in-process: fast)."""
    from src.config.errors import ConfigError
    from src.training.run import run_training

    cases = [
        ("seed=99999999999", "seed"),
        ("model.optimizer.lr=-1", "model.optimizer.lr"),
        ("data.grid_size=40000", "data.grid_size"),
        ("data.long_failure_p=0", "data.long_failure_p"),
        ("logger.tracking_uri=garbage://x", "logger.tracking_uri"),
    ]
    for override, key in cases:
        cfg = compose_train(["debug=tiny", override], tmp_path)
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            run_training(cfg)
    for key, value in (
        ("paths.cache_dir", "/proc/self/nocache"),
        ("logger.tracking_uri", "sqlite:////proc/self/x/m.db"),
    ):
        cfg = compose_train(["debug=tiny"], tmp_path)
        node, leaf = key.rsplit(".", 1)
        cfg[node.split(".")[0]][leaf] = value
        with pytest.raises(ConfigError, match="not writable"):
            run_training(cfg)
    assert not (tmp_path / "mlruns").exists() and not (tmp_path / "cache").exists()
