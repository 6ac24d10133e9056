"""Multirun on every launcher: one MLflow run per job in a shared sqlite store, failures isolated."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import pytest
import yaml
from mlflow.tracking import MlflowClient

from src.config.sweeps import sweep_jobs
from tests.helpers import EPOCH_SLEEP, FAULT, REPO, compose_train, needs_affinity, one_core, wait_until

# The SLURM tests submit real jobs, requeue one and read the queue: on a cluster of the suite's own only (CI starts
# one, `bash .ci/slurm.sh start`, and sets SWAP_TEST_SLURM=1), never a shared cluster that a login node reaches.
SLURM_TEST_CLUSTER = bool(os.environ.get("SWAP_TEST_SLURM")) and shutil.which("sbatch") is not None
SLURM_SKIP = "submits SLURM jobs: SWAP_TEST_SLURM=1 on a cluster of its own (bash .ci/slurm.sh start, as root)"
# The cluster has two CPUs: its tests run one after the other on one test worker (--dist loadgroup), so that the
# Optuna test's two trials find both free (a CI run had the requeue test's job on one, and the trials ran in turn).
ON_THE_TEST_CLUSTER = pytest.mark.xdist_group("slurm-cluster")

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


def _multirun_args(tmp: Path, experiment: str, *overrides: str, tiny=TINY) -> list[str]:
    return [
        sys.executable,
        "train.py",
        "-m",
        *overrides,
        *tiny,
        f"logger.experiment_name={experiment}",
        f"paths.mlruns_dir={tmp / 'mlruns'}",
        f"paths.cache_dir={tmp / 'cache'}",
        f"hydra.sweep.dir={tmp / 'sweep'}",
    ]


def _multirun(tmp: Path, experiment: str, *overrides: str, timeout=900) -> subprocess.CompletedProcess:
    args = _multirun_args(tmp, experiment, *overrides)
    return subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=timeout)


def test_the_failure_sweep_preset_expands_to_its_five_jobs():
    """What the basic sweeper launches for ``-m experiment=failure_sweep``, from the preset's sweeper params."""
    jobs = sweep_jobs(["experiment=failure_sweep", "seed=3"], REPO / "conf", "train")
    assert jobs == [
        ["experiment=failure_sweep", "seed=3", f"data.failure_p={p}"] for p in ("0.0", "0.1", "0.2", "0.3", "0.5")
    ]


@pytest.mark.parametrize(
    "bad,named",
    [
        ("data.failure_p=0.1,1.5", "2 of 4 sweep jobs are invalid, so none was started: [seed=0 data.failure_p=1.5]"),
        ("hydra/launcher=processes hydra.launcher.n_jobs=0", "n_jobs=0"),
        ("hydra/launcher=ray", "hydra/launcher='ray' is not a known option; allowed: basic, processes"),
        ("hydra/sweeper=nope", "hydra/sweeper='nope'"),
        ("hydra/launcher=processes,basic", "Hydra cannot sweep"),
        ("hydra/launcher=null", "hydra/launcher needs an option: one of basic"),
        ("~hydra/launcher", "~hydra/launcher is not allowed"),
        ("hydra/launcher=processes hydra.launcher.n_jobs=abc", "'abc' of type 'str' could not be converted"),
        ("--cfg job", "-m cannot be combined with --cfg"),
        ("hparams_search=optuna hydra.sweeper.storage=nosuch://x", "hydra.sweeper.storage=nosuch://x cannot be used"),
        ("hparams_search=optuna hydra.sweeper.n_trials=0", "hydra.sweeper.n_trials=0 is not allowed"),
    ],
)
def test_a_bad_sweep_value_runs_nothing_and_is_named_in_one_line(bad, named, tmp_path):
    """Bad values, unknown launchers or sweepers, and a mode flag beside -m: one line, exit 2, nothing made."""
    proc = subprocess.run(
        _multirun_args(tmp_path, "bad", "seed=0,1", *bad.split()),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), proc.stderr[-3000:]
    assert named in lines[0], lines[0]
    assert (
        not (tmp_path / "mlruns").exists() and not (tmp_path / "sweep").exists() and not (tmp_path / "cache").exists()
    )


def test_the_processes_launcher_keeps_each_jobs_result_and_names_every_failed_one(tmp_path):
    """Three jobs of a bare Hydra app on hydra/launcher=processes: one returns, one raises, one is killed by a
    signal. Each runs in its own process, the others are not disturbed, and the sweep's summary line, its last,
    names both failures; exit status 1."""
    proc = subprocess.run(
        [sys.executable, "tests/apps/jobs.py", "-m", "hydra/launcher=processes", "hydra.launcher.n_jobs=2",
         "+x=ok,raise,die", f"hydra.sweep.dir={tmp_path}"],
        cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out[-3000:]
    assert (
        f"sweep: 2 of 3 jobs failed: #1 (+x=raise) raised an error (its log is in {tmp_path}/1); "
        "#2 (+x=die) was killed by signal SIGKILL"
    ) in out, out[-3000:]
    assert "Traceback" not in out and out.strip().splitlines()[-1].endswith("was killed by signal SIGKILL"), out[-2000:]
    assert (tmp_path / "0" / "jobs.log").exists() and (tmp_path / "0" / ".hydra" / "overrides.yaml").exists()


def _runs(tmp: Path, experiment: str):
    client = MlflowClient(f"sqlite:///{tmp}/mlruns/mlflow.db")
    return client.search_runs([client.get_experiment_by_name(experiment).experiment_id])


@needs_affinity
def test_processes_launcher_n_jobs_minus_one_is_the_usable_cores():
    """``hydra.launcher.n_jobs=-1`` runs one job per core the sweep may use (its CPU affinity: a SLURM allocation,
    taskset), not per core of the machine (the calling thread's affinity is narrowed for the check, then put back)."""
    from hydra_plugins.swap_cubes_launcher.processes_launcher import ProcessesLauncher

    with one_core() as mask:
        assert ProcessesLauncher(n_jobs=-1).n_jobs == 1
    assert ProcessesLauncher(n_jobs=-1).n_jobs == len(mask)


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_a_failing_sweep_job_fails_alone(tmp_path):
    """eps=-1 passes the config checks and fails in torch.optim.Adam: on two processes-launcher jobs at once that
    job's run is FAILED, the other FINISHED, and the sweep exits nonzero."""
    proc = _multirun(
        tmp_path, "fs", "model.optimizer.eps=1e-8,-1.0", "hydra/launcher=processes", "hydra.launcher.n_jobs=2"
    )
    assert proc.returncode != 0, "a failed job is reported, not swallowed"
    status = {float(r.data.params["model/optimizer/eps"]): r.info.status for r in _runs(tmp_path, "fs")}
    assert status == {1e-8: "FINISHED", -1.0: "FAILED"}


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_a_killed_sweep_job_fails_alone_is_marked_killed_and_resumes(tmp_path):
    """Three jobs on hydra/launcher=processes, two at a time. A kill -9 of job #1 in its second epoch: #0 finishes
    with every metric, #2 starts, and the sweep marks #1's run KILLED itself. Then a SIGTERM to the sweep stops #2,
    whose run closes as KILLED. The summary line names both and the sweep exits 143; resume=true then finishes #1
    in that same MLflow run."""
    tiny = [o for o in TINY if not o.startswith("trainer.max_epochs")] + ["trainer.max_epochs=2", FAULT]
    args = _multirun_args(tmp_path, "pk", "data.failure_p=0.0,0.1,0.2", "hydra/launcher=processes", tiny=tiny)
    log = tmp_path / "sweep.log"

    def wait_for(what, done):
        wait_until(done, proc, what, detail=lambda: log.read_text()[-3000:])

    def status(job: str):
        run = {r.data.tags.get("sweep_job"): r for r in _runs(tmp_path, "pk")}.get(job)
        return run and run.info.status

    with log.open("w") as out:
        proc = subprocess.Popen(
            args, cwd=REPO, stdout=out, stderr=subprocess.STDOUT, env={**os.environ, EPOCH_SLEEP: "1"}
        )
        sweep = tmp_path / "sweep"
        wait_for("job 1's first epoch", (sweep / "1" / "checkpoints" / "last.ckpt").exists)
        os.kill(int((sweep / "1" / ".lock").read_text()), signal.SIGKILL)
        wait_for("job 1 marked KILLED", lambda: status("1") == "KILLED")
        wait_for("job 0 finished", lambda: status("0") == "FINISHED")
        wait_for("job 2's first epoch", (sweep / "2" / "checkpoints" / "last.ckpt").exists)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=300) == 128 + signal.SIGTERM
    text = log.read_text()
    assert (
        "sweep: 2 of 3 jobs failed: #1 (data.failure_p=0.1) was killed by signal SIGKILL; "
        "#2 (data.failure_p=0.2) was stopped by SIGTERM (exit status 143)"
    ) in text, text[-3000:]
    runs = {r.data.tags["sweep_job"]: r for r in _runs(tmp_path, "pk")}
    assert {k: r.info.status for k, r in runs.items()} == {"0": "FINISHED", "1": "KILLED", "2": "KILLED"}
    assert [float(runs[k].data.params["data/failure_p"]) for k in "012"] == [0.0, 0.1, 0.2]
    assert len({r.data.tags["sweep_id"] for r in runs.values()}) == 1
    finished = set(runs["0"].data.metrics)
    assert set(runs["1"].data.metrics) < finished

    from src.training.run import run_training

    # What `python train.py <job #1's overrides> resume=true` runs, in-process.
    job1 = [a for a in args[3:] if a not in ("hydra/launcher=processes", "data.failure_p=0.0,0.1,0.2")]
    run_training(
        compose_train([*job1, "data.failure_p=0.1", "resume=true", f"paths.resume_search_dirs=[{sweep}]"], tmp_path)
    )
    again = {r.data.tags["sweep_job"]: r for r in _runs(tmp_path, "pk")}
    assert again["1"].info.run_id == runs["1"].info.run_id and again["1"].info.status == "FINISHED"
    assert set(again["1"].data.metrics) == finished


def _submitit_job_span(log: Path) -> tuple[datetime, datetime]:
    """When a submitit job started and completed, from the lines submitit writes to its log."""
    stamps = {}
    for line in log.read_text().splitlines():
        for event in ("Starting with JobEnvironment", "Job completed successfully"):
            if line.startswith("submitit INFO (") and event in line:
                stamps.setdefault(event, datetime.strptime(line[15:38], "%Y-%m-%d %H:%M:%S,%f"))
    return stamps["Starting with JobEnvironment"], stamps["Job completed successfully"]


@ON_THE_TEST_CLUSTER
@pytest.mark.slow
@pytest.mark.skipif(not SLURM_TEST_CLUSTER, reason=SLURM_SKIP)
def test_optuna_runs_two_trials_at_once_as_slurm_jobs(tmp_path):
    """hparams_search=optuna with n_jobs=2 through a real SLURM controller (.ci/slurm.sh starts one in CI): two
    trials of one study at once (one CPU each: what CI's 2-CPU node runs at once), the study in a database
    (PostgreSQL in CI), each trial a SLURM job logging to a real tracking server (PostgreSQL behind it in CI). Two
    FINISHED runs, each tagged with its own SLURM job id and the node it ran on, their checkpoints in the server's
    artifact store, their metrics the study's values."""
    import optuna

    from tests.helpers import backend_store, drop_store, free_port, start_server

    port, store, storage = free_port(), backend_store(tmp_path), backend_store(tmp_path, "optuna")
    server = start_server(tmp_path, port, store)
    uri = f"http://127.0.0.1:{port}"
    try:
        proc = _multirun(
            tmp_path,
            "slurm",
            "hparams_search=optuna",
            "hydra.sweeper.n_trials=2",
            "hydra.sweeper.n_jobs=2",
            f"hydra.sweeper.storage={storage}",
            "hydra/launcher=submitit_slurm",
            "hydra.launcher.cpus_per_task=1",
            "hydra.launcher.timeout_min=10",
            f"hydra.launcher.submitit_folder={tmp_path}/submitit/%j",
            f"logger.tracking_uri={uri}",
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        client = MlflowClient(uri)
        experiment = client.get_experiment_by_name("slurm")
        runs = client.search_runs([experiment.experiment_id])
        assert experiment.artifact_location.startswith("mlflow-artifacts:")
        for run in runs:  # each run's checkpoint went to the server's artifact store, under the run's id
            assert list((tmp_path / "artifacts" / experiment.experiment_id / run.info.run_id).rglob("best.ckpt"))
        trials = optuna.load_study(study_name="swap-cubes", storage=storage).trials
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
        drop_store(store)
        drop_store(storage)
    assert [t.state.name for t in trials] == ["COMPLETE"] * 2
    by_job = {int(r.data.tags["sweep_job"]): r for r in runs}
    assert sorted(by_job) == [t.number for t in trials]
    for trial in trials:
        run = by_job[trial.number]
        assert int(run.data.params["data/batch_size"]) == trial.params["data.batch_size"]
        assert run.data.metrics["val/action_acc"] == pytest.approx(trial.value)
    assert {r.info.status for r in runs} == {"FINISHED"}
    assert len({r.data.tags["slurm.job_id"] for r in runs}) == 2
    # At once: each job started (submitit's first line, before the trial's imports) before the other ended.
    spans = [_submitit_job_span(log) for log in (tmp_path / "submitit").glob("*/*_log.out")]
    assert len(spans) == 2 and max(s for s, _ in spans) < min(e for _, e in spans), spans
    nodes = subprocess.run(["sinfo", "-h", "-o", "%n"], capture_output=True, text=True, check=True).stdout.split()
    assert {r.data.tags["slurm.node"] for r in runs} <= set(nodes)


@ON_THE_TEST_CLUSTER
@pytest.mark.slow
@pytest.mark.skipif(not SLURM_TEST_CLUSTER, reason=SLURM_SKIP)
@pytest.mark.usefixtures("seeded_store")
def test_a_requeued_slurm_job_comes_back_into_its_own_run(tmp_path):
    """`scontrol requeue` in mid-fit: SLURM stops the job and runs it again, and the job goes on from its own
    last checkpoint (SLURM_RESTART_COUNT) in the same MLflow run, which ends FINISHED with every epoch once."""
    args = _multirun_args(
        tmp_path,
        "requeue",
        "hydra/launcher=submitit_slurm",
        "hydra.launcher.cpus_per_task=1",
        "hydra.launcher.timeout_min=10",
        f"hydra.launcher.submitit_folder={tmp_path}/submitit/%j",
        FAULT,
        tiny=[*TINY, "trainer.max_epochs=4"],
    )
    sweep = subprocess.Popen(
        args,
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, EPOCH_SLEEP: "2"},
    )
    try:
        last = tmp_path / "sweep" / "0" / "checkpoints" / "last.ckpt"
        wait_until(last.is_file, sweep, "the job's first checkpoint", timeout=300)
        # This sweep's own job (the %j of its submitit folder): the queue may hold others' (another test's, a user's).
        (job_id,) = [p.name for p in (tmp_path / "submitit").iterdir() if p.name.isdigit()]
        subprocess.run(["scontrol", "requeue", job_id], check=True)
        # SLURM holds a requeued job back (its begin time; this test took 3.7 min without this line): make it eligible now.
        for _ in range(120):
            state = subprocess.run(["squeue", "-h", "-j", job_id, "-o", "%T"], capture_output=True, text=True).stdout
            if state.strip() == "PENDING":
                subprocess.run(["scontrol", "update", f"JobId={job_id}", "StartTime=now"], capture_output=True)
                break
            time.sleep(0.5)
        _, stderr = sweep.communicate(timeout=600)
    finally:
        if sweep.poll() is None:
            sweep.kill()
    assert sweep.returncode == 0, stderr[-3000:]
    (run,) = _runs(tmp_path, "requeue")
    assert run.info.status == "FINISHED"
    client = MlflowClient(f"sqlite:///{tmp_path}/mlruns/mlflow.db")
    steps = sorted(m.step for m in client.get_metric_history(run.info.run_id, "val/loss"))
    assert steps == list(range(4)), "every epoch once"
    assert run.data.tags["slurm.job_id"] == job_id
    logs = "".join(f.read_text() for f in (tmp_path / "sweep" / "0").glob("*.log"))
    assert f"resuming {last}" in logs, "the second start went on from the first one's checkpoint"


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
def test_a_killed_optuna_search_goes_on_to_n_trials(tmp_path):
    """hparams_search=optuna with a sqlite storage, n_trials=3: kill -9 of the sweep in trial 1's training, after
    trial 0 finished. The same command again marks trial 1 FAIL (its sweep is gone), runs trials 2 and 3, and stops:
    three finished trials in the one study, each one FINISHED MLflow run whose metric is the trial's value, and the
    best of them in optimization_results.yaml."""
    import optuna

    tiny = [o for o in TINY if not o.startswith("trainer.max_epochs")] + ["trainer.max_epochs=2", FAULT]
    storage = f"sqlite:///{tmp_path}/optuna.db"
    args = _multirun_args(
        tmp_path,
        "op",
        "hparams_search=optuna",
        "hydra.sweeper.n_trials=3",
        f"hydra.sweeper.storage={storage}",
        # Where the next train.py looks for runs a dead process left RUNNING (multirun/ by default).
        f"paths.resume_search_dirs=[{tmp_path / 'sweep'}]",
        tiny=tiny,
    )
    log = tmp_path / "sweep.log"

    def states():
        try:
            return [t.state.name for t in optuna.load_study(study_name="swap-cubes", storage=storage).trials]
        except KeyError:  # the study is not made yet
            return []

    with log.open("w") as out:
        proc = subprocess.Popen(
            args, cwd=REPO, stdout=out, stderr=subprocess.STDOUT, env={**os.environ, EPOCH_SLEEP: "1"}
        )
        wait_until(
            lambda: states() == ["COMPLETE", "RUNNING"] and (tmp_path / "sweep/1/checkpoints/last.ckpt").exists(),
            proc,
            "trial 1's first epoch",
            detail=lambda: log.read_text()[-3000:],
        )
        proc.kill()
        proc.wait(timeout=60)
    assert states() == ["COMPLETE", "RUNNING"]

    again = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stderr[-3000:]
    study = optuna.load_study(study_name="swap-cubes", storage=storage)
    assert [t.state.name for t in study.trials] == ["COMPLETE", "FAIL", "COMPLETE", "COMPLETE"]
    runs = {r.data.tags["sweep_job"]: r for r in _runs(tmp_path, "op")}
    assert {k: r.info.status for k, r in runs.items()} == {
        "0": "FINISHED",
        "1": "KILLED",
        "2": "FINISHED",
        "3": "FINISHED",
    }
    for trial in study.trials:  # job numbers are trial numbers
        run = runs[str(trial.number)]
        assert float(run.data.params["model/optimizer/lr"]) == pytest.approx(trial.params["model.optimizer.lr"])
        if trial.state.name == "COMPLETE":
            assert run.data.metrics["val/action_acc"] == pytest.approx(trial.value)
    best = yaml.safe_load((tmp_path / "sweep" / "optimization_results.yaml").read_text())
    assert best["n_trials"] == 3 and best["best_value"] == pytest.approx(study.best_value)
    assert best["best_value"] == pytest.approx(
        max(r.data.metrics["val/action_acc"] for r in runs.values() if r.info.status == "FINISHED")
    )
    assert set(best["best_params"]) == {"model.optimizer.lr", "data.batch_size", "model.net.hidden_size"}


def test_an_optuna_storage_that_is_mlflows_store_or_no_database_is_refused(tmp_path, seeded_store):
    import sqlite3

    from src.config.errors import ConfigError
    from src.config.sweeps import check_sweep
    from src.training.model_kinds import PLANNER

    not_a_db = tmp_path / "notes.db"
    not_a_db.write_text("my notes\n")
    cases = [(seeded_store, "is an MLflow tracking store"), (not_a_db, "is a file but no SQLite database")]
    for path, words in cases:
        before = path.read_bytes()
        argv = ["-m", "hparams_search=optuna", f"hydra.sweeper.storage=sqlite:///{path}", "seed=0,1"]
        with pytest.raises(ConfigError, match=words) as info:
            check_sweep(argv, REPO / "conf", "train", PLANNER.check)
        assert "\n" not in str(info.value) and path.read_bytes() == before
    tables = {r[0] for r in sqlite3.connect(seeded_store).execute("select name from sqlite_master where type='table'")}
    assert "studies" not in tables


def _objective_sweep(tmp_path, name: str, n_trials: int, *extra: str, env: dict | None = None):
    """tests/apps/objective.py under hydra/sweeper=optuna_study, its study in ``tmp_path/optuna.db``."""
    return subprocess.run(
        [sys.executable, "tests/apps/objective.py", "-m", "hydra/sweeper=optuna_study",
         f"hydra.sweeper.storage=sqlite:///{tmp_path}/optuna.db", "hydra.sweeper.study_name=s",
         f"hydra.sweeper.n_trials={n_trials}", "+hydra.sweeper.sampler={_target_: optuna.samplers.TPESampler, seed: 0}",
         "+x=interval(0,1)", f"hydra.sweep.dir={tmp_path}/{name}", *extra],
        cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO), **(env or {})}, capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip


def _trials(tmp_path):
    import optuna

    return optuna.load_study(study_name="s", storage=f"sqlite:///{tmp_path}/optuna.db").trials


@pytest.mark.slow
def test_a_resumed_optuna_study_draws_new_points(tmp_path):
    assert _objective_sweep(tmp_path, "first", 2).returncode == 0
    assert _objective_sweep(tmp_path, "again", 4).returncode == 0, "the same command, n_trials raised"
    points = [t.params["+x"] for t in _trials(tmp_path)]
    assert len(points) == 4 and len(set(points)) == 4, points


@pytest.mark.slow
def test_a_lost_job_of_an_optuna_batch_keeps_its_finished_sibling(tmp_path):
    proc = _objective_sweep(tmp_path, "lost", 2, "hydra/launcher=processes", "hydra.launcher.n_jobs=2",
                            "hydra.sweeper.n_jobs=2", env={"SWAP_TEST_DIE_JOB": "0"})  # fmt: skip
    out = proc.stdout + proc.stderr  # Hydra logs to stdout
    assert proc.returncode == 1 and "#0 (+x=" in out and "was killed by signal SIGKILL" in out, out[-3000:]
    (lost, done) = _trials(tmp_path)
    assert lost.state.name == "FAIL" and done.state.name == "COMPLETE" and done.value == done.params["+x"]
    again = _objective_sweep(tmp_path, "again", 2, "hydra/launcher=processes", "hydra.launcher.n_jobs=2",
                             "hydra.sweeper.n_jobs=2")  # fmt: skip
    assert again.returncode == 0 and [t.state.name for t in _trials(tmp_path)] == ["FAIL", "COMPLETE", "COMPLETE"]


@pytest.mark.slow
def test_jobs_killed_with_their_sweep_while_drawing_data_never_open_a_run(tmp_path):
    """kill -9 of a processes-launcher sweep while its two jobs generate a large training set: the jobs end with
    it (they watch their parent from their first line), and no MLflow run is opened."""
    import psutil

    proc = subprocess.Popen(
        _multirun_args(tmp_path, "orphans", "seed=0,1", "hydra/launcher=processes", "hydra.launcher.n_jobs=2",
                       tiny=[*TINY, "data.n_train=400000"]),
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    sweep = psutil.Process(proc.pid)
    wait_until(lambda: len(sweep.children()) >= 2 and len(list((tmp_path / "sweep").glob("*/.hydra"))) >= 2,
               proc, "both jobs' start", 240)  # fmt: skip
    time.sleep(3)  # into the data generation (400,000 episodes: tens of seconds)
    jobs = sweep.children(recursive=True)
    assert not list((tmp_path / "sweep").glob("*/run.json")), "still drawing data"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    gone, alive = psutil.wait_procs(jobs, timeout=30)
    assert not alive, f"jobs ran on after their sweep was killed: {alive}"
    db = tmp_path / "mlruns" / "mlflow.db"
    exp = MlflowClient(f"sqlite:///{db}").get_experiment_by_name("orphans") if db.exists() else None
    assert exp is None or not MlflowClient(f"sqlite:///{db}").search_runs([exp.experiment_id])
