"""The MLflow store and experiment, and what every run records about itself. Imports nothing from the project
but its root (the checkout's path, for the git commit)."""

from __future__ import annotations

import fcntl
import importlib.metadata
import os
import platform
import subprocess
import sys
from pathlib import Path

from src import REPO_ROOT

# The experiment tag from which MLflow 3's UI picks its landing page: the runs, not GenAI traces.
EXPERIMENT_KIND_TAG, EXPERIMENT_KIND = "mlflow.experimentKind", "custom_model_development"
# Where train.py, evaluate.py and figures.py read and write runs unless told otherwise (conf/logger/mlflow.yaml
# spells the same path through ${paths.mlruns_dir}).
DEFAULT_TRACKING_URI = f"sqlite:///{REPO_ROOT}/mlruns/mlflow.db"
# Packages whose versions every run logs (as tags ``version.<name>``).
VERSIONED_PACKAGES = ("torch", "lightning", "mlflow", "hydra-core", "omegaconf", "numpy", "robosuite", "mujoco")


def package_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in VERSIONED_PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def git_commit() -> tuple[str, bool]:
    """(commit sha or "unknown", whether the work tree has uncommitted changes)."""
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = bool(
            subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=REPO_ROOT,
                capture_output=True,
                text=True,
                check=True,
            ).stdout.strip()
        )
        return sha, dirty
    except (OSError, subprocess.CalledProcessError):
        return "unknown", False


def run_tags() -> dict[str, str]:
    """Tags every run (training or evaluation) carries: versions, git commit, command line."""
    sha, dirty = git_commit()
    tags = {f"version.{k}": v for k, v in package_versions().items()}
    tags["mlflow.source.git.commit"] = sha
    tags["git.dirty"] = str(dirty).lower()
    tags["command"] = " ".join(sys.argv)
    tags.update(slurm_tags())
    return tags


# SLURM's environment in a job (sbatch, srun, submitit_slurm), as run tags.
SLURM_TAGS = {
    "SLURM_JOB_ID": "slurm.job_id",
    "SLURM_ARRAY_JOB_ID": "slurm.array_job_id",
    "SLURM_ARRAY_TASK_ID": "slurm.array_task_id",
    "SLURMD_NODENAME": "slurm.node",
    "SLURM_CLUSTER_NAME": "slurm.cluster",
}


def slurm_tags() -> dict[str, str]:
    """The SLURM job this process runs in, if any: its id, array job and task, node and cluster."""
    return {tag: os.environ[var] for var, tag in SLURM_TAGS.items() if os.environ.get(var)}


def sqlite_path(tracking_uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI, else None."""
    return Path(tracking_uri.removeprefix("sqlite:///")) if tracking_uri.startswith("sqlite:///") else None


def ensure_sqlite_store(path: Path) -> None:
    """Create a sqlite store safely for any number of processes and any kill.

    MLflow's first-time table setup takes seconds and is neither atomic nor safe against a second process
    doing the same. Here one process at a time (an exclusive lock on ``<db>.lock``) builds the tables in a
    temporary file and renames it into place: other processes wait and then find a finished store, and a kill
    leaves at most a temporary file that the next creator removes.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        return
    from mlflow.tracking import MlflowClient

    with open(path.with_name(path.name + ".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, also when the process dies
        if path.exists():  # another process built it while we waited
            return
        for stale in path.parent.glob(f".{path.name}.*.tmp"):
            stale.unlink()
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            # Runs the migrations. The client's cached connection to the file stays idle (no lock held) and
            # follows it through the rename, which is atomic on POSIX.
            MlflowClient(tracking_uri=f"sqlite:///{tmp}").search_experiments(max_results=1)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()


class TrackingServerUnavailable(RuntimeError):
    """The tracking server stopped answering during a run; ``str()`` is the one line the user gets."""


# MLflow's own HTTP settings (mlflow.environment_variables), bounded so that a dead server ends a run within about a
# minute, where MLflow's defaults (7 retries, backoff factor 2, 120 s timeout) wait many minutes per request.
HTTP_SETTINGS = {
    "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "3",
    "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1",
    "MLFLOW_HTTP_REQUEST_TIMEOUT": "20",
}


def is_server(tracking_uri: str | None) -> bool:
    return bool(tracking_uri) and str(tracking_uri).startswith(("http://", "https://"))


def bound_http_retries(tracking_uri: str | None) -> None:
    """Against a tracking server, `HTTP_SETTINGS` for this process and its children, where the user set none."""
    if is_server(tracking_uri):
        for key, value in HTTP_SETTINGS.items():
            os.environ.setdefault(key, value)


def server_unavailable(
    exc: BaseException, tracking_uri: str | None, run_started: bool = True, resume: str = "resume=true"
) -> TrackingServerUnavailable | None:
    """The one-line error for ``exc`` if it comes from a tracking server that stopped answering (a refused or
    timed-out connection anywhere in its chain) or answered with a server error (HTTP 5xx), else None. Its advice
    says what exists: with ``run_started``, a run to resume (with ``resume``); without, nothing to resume."""
    if not is_server(tracking_uri):
        return None
    import requests
    from mlflow.exceptions import MlflowException

    advice = (
        f"the run and what it finished are kept: once the server answers again, rerun the same command with {resume}"
        if run_started
        else "no run was started: rerun the same command once the server answers"
    )
    seen, e = set(), exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        gone = isinstance(e, requests.exceptions.ConnectionError | requests.exceptions.Timeout)
        if gone or "Max retries exceeded" in str(e):
            return TrackingServerUnavailable(
                f"the tracking server {tracking_uri} stopped answering ({type(e).__name__}); {advice}"
            )
        if isinstance(e, MlflowException) and e.get_http_status_code() >= 500:
            said = " ".join(str(e).split())[:200]
            return TrackingServerUnavailable(
                f"the tracking server {tracking_uri} failed (HTTP {e.get_http_status_code()}: {said}); {advice}"
            )
        e = e.__cause__ or e.__context__
    return None


# How long the first request to a tracking server may take before a command gives up, with no retries: a server that
# accepts connections and never answers ends the command here, before any run exists.
FIRST_ANSWER_TIMEOUT_S = 10


def check_server_answers(tracking_uri: str | None) -> None:
    """A tracking server answers its ``/health`` within `FIRST_ANSWER_TIMEOUT_S` (any status is an answer), else
    `TrackingServerUnavailable` saying that no run was started."""
    if not is_server(tracking_uri):
        return
    import requests

    try:
        requests.get(f"{str(tracking_uri).rstrip('/')}/health", timeout=FIRST_ANSWER_TIMEOUT_S)
    except requests.exceptions.RequestException as exc:
        raise TrackingServerUnavailable(
            f"the tracking server {tracking_uri} did not answer within {FIRST_ANSWER_TIMEOUT_S} s "
            f"({type(exc).__name__}); no run was started: rerun the same command once the server answers"
        ) from exc


def server_gone(exc: BaseException, tracking_uri: str | None, timeout: float = 2.0) -> bool:
    """Whether ``exc`` came from a tracking server (`server_unavailable`) that still does not answer one request to
    its ``/health``, with no retries (any status is an answer: a proxy's 404 too). Such a run is left RUNNING there,
    to be resumed; a server that answers again, or one that only erred or was slow,
    is still told."""
    if server_unavailable(exc, tracking_uri) is None:
        return False
    import requests

    try:
        requests.get(f"{tracking_uri.rstrip('/')}/health", timeout=timeout)
    except requests.exceptions.RequestException:
        return True
    return False


def experiment_location(tracking_uri: str, artifact_location: str | None) -> str | None:
    """Where a new experiment keeps its artifacts. A local path (the config's default, under mlruns/) serves a
    local store only: against a tracking server (http, https) it is left out, so that the server's own artifact
    store (its proxied ``mlflow-artifacts:/`` or its default root) takes every artifact and nothing lands on the
    client. A URI (``s3://...``, ``mlflow-artifacts:/...``, ``file://...``) is the user's choice, passed as is."""
    if not artifact_location:
        return None
    if "://" in str(artifact_location) or str(artifact_location).startswith("mlflow-artifacts:"):
        return str(artifact_location)
    if is_server(tracking_uri):
        return None
    return Path(artifact_location).resolve().as_uri()


def ensure_experiment(tracking_uri: str, experiment_name: str, artifact_location: str | None) -> str:
    """Create the store (see `ensure_sqlite_store`) and the experiment if needed; return the experiment id.

    The experiment is tagged ``mlflow.experimentKind=custom_model_development`` so that the MLflow UI opens
    on its runs rather than on the GenAI tracing page.
    """
    import mlflow
    from mlflow.tracking import MlflowClient

    db = sqlite_path(tracking_uri)
    if db is not None:
        ensure_sqlite_store(db)
    client = MlflowClient(tracking_uri=tracking_uri)
    exp = client.get_experiment_by_name(experiment_name)
    if exp is None:
        try:
            client.create_experiment(
                experiment_name, artifact_location=experiment_location(tracking_uri, artifact_location)
            )
        except mlflow.exceptions.MlflowException:
            pass  # another process created it between our lookup and create
        exp = client.get_experiment_by_name(experiment_name)
        if exp is None:
            raise RuntimeError(f"MLflow experiment {experiment_name!r} could not be created at {tracking_uri}")
    if exp.tags.get(EXPERIMENT_KIND_TAG) != EXPERIMENT_KIND:
        try:
            client.set_experiment_tag(exp.experiment_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND)
        except mlflow.exceptions.MlflowException:
            # Jobs starting at once on a new experiment each insert the tag; one that loses the race fails on the
            # unique key, and the tag is there.
            if client.get_experiment(exp.experiment_id).tags.get(EXPERIMENT_KIND_TAG) != EXPERIMENT_KIND:
                raise
    return exp.experiment_id


def start_system_metrics(run_id: str, tracking_uri: str, resumed: bool, interval_s: float = 5.0):
    """MLflow's CPU, memory and disk sampling for the run, every ``interval_s``; call ``.finish()`` at the end."""
    from mlflow.system_metrics.system_metrics_monitor import SystemMetricsMonitor

    monitor = SystemMetricsMonitor(
        run_id, sampling_interval=interval_s, resume_logging=resumed, tracking_uri=tracking_uri
    )
    monitor.start()
    return monitor
