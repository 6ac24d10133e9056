"""Run directories: the record that names a directory's MLflow run, and the lock a live process holds on it.

Every training run directory holds ``run.json`` (the run key, the keyed config, the MLflow run id and its store),
every evaluation's ``evaluation.json`` (its identity, the MLflow run id and its store), and, while a process works
in it, an exclusive lock on ``.lock``. The lock is how two processes never attach to one run, and how a RUNNING run
whose process died (kill -9) is told from a live one.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
from pathlib import Path

from omegaconf import DictConfig

log = logging.getLogger(__name__)

RUN_FILE = "run.json"  # in each run's output dir: what resume needs to find and continue it
EVALUATION_FILE = "evaluation.json"  # in each evaluation's output dir: what eval.resume needs
RECORDS = (RUN_FILE, EVALUATION_FILE)
LOCK_FILE = ".lock"


class RunDirLock:
    """An exclusive, non-blocking lock on a run directory, held for as long as this process works in it."""

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / LOCK_FILE
        self._f = None

    def acquire(self) -> bool:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        f = open(self.path, "a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            return False
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        self._f = f
        return True

    def owner(self) -> str:
        try:
            return self.path.read_text().strip() or "?"
        except OSError:
            return "?"

    def release(self) -> None:
        if self._f is not None:
            self._f.close()  # closing drops the flock
            self._f = None

    def is_held_elsewhere(self) -> bool:
        if not self.path.exists():
            return False
        if self.acquire():
            self.release()
            return False
        return True


def read_run_file(path: Path) -> dict | None:
    """A run.json's content; None for a damaged or half-copied one (not a run this process can continue)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        log.warning("ignoring unreadable %s", path)
        return None


def write_run_file(run_dir: Path, info: dict) -> None:
    """``run_dir/run.json``, written atomically."""
    tmp = Path(run_dir) / f".{RUN_FILE}.tmp"
    tmp.write_text(json.dumps(info, default=str))
    os.replace(tmp, Path(run_dir) / RUN_FILE)


def same_store(cfg: DictConfig, info: dict) -> bool:
    """Whether a run.json's run is in the MLflow store this config tracks to."""
    return cfg.get("logger") is not None and info.get("tracking_uri") in (None, cfg.logger.tracking_uri)


def run_status(cfg: DictConfig, info: dict) -> str | None:
    """The MLflow status of the run.json's run in this config's store; None when it has no run there."""
    if not info.get("mlflow_run_id") or not same_store(cfg, info):
        return None
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    try:
        return MlflowClient(cfg.logger.tracking_uri).get_run(info["mlflow_run_id"]).info.status
    except MlflowException as exc:
        if exc.error_code == "RESOURCE_DOES_NOT_EXIST":  # the run was deleted from the store
            return None
        raise


def mark_killed_if_orphaned(cfg: DictConfig, run_dir: Path) -> str | None:
    """The MLflow run of ``run_dir`` (a training run's or an evaluation's) marked KILLED if it is RUNNING and no
    process holds the directory's lock; its id, or None."""
    from mlflow.tracking import MlflowClient

    record = next((run_dir / name for name in RECORDS if (run_dir / name).is_file()), None)
    info = read_run_file(record) if record is not None else None
    if info is None or run_status(cfg, info) != "RUNNING" or RunDirLock(run_dir).is_held_elsewhere():
        return None
    MlflowClient(cfg.logger.tracking_uri).set_terminated(info["mlflow_run_id"], "KILLED")
    log.warning("MLflow run %s was left RUNNING by a dead process; marked KILLED", info["mlflow_run_id"])
    return info["mlflow_run_id"]


def record_files(cfg: DictConfig, name: str = RUN_FILE) -> list[Path]:
    """Every ``name`` (run.json, evaluation.json) under ``paths.resume_search_dirs``, the newest first."""
    files = []
    for root in cfg.paths.resume_search_dirs:
        files += list(Path(root).glob(f"**/{name}")) if Path(root).is_dir() else []
    return sorted(files, key=lambda p: p.stat().st_mtime, reverse=True)


def mark_orphans_killed(cfg: DictConfig) -> list[str]:
    """Training runs and evaluations left RUNNING by a process that died (no one holds their directory's lock) are
    marked KILLED; resume still accepts them. Returns their run ids."""
    if cfg.get("logger") is None:
        return []
    uri = str(cfg.logger.tracking_uri)
    if uri.startswith("sqlite:///") and not Path(uri.removeprefix("sqlite:///")).exists():
        return []  # no store yet, so no run in it (and no store is created here, outside the safe path)
    found = [f.parent for name in RECORDS for f in record_files(cfg, name)]
    return [run_id for run_dir in dict.fromkeys(found) if (run_id := mark_killed_if_orphaned(cfg, run_dir))]
