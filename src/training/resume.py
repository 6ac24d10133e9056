"""Resuming an interrupted training run: which runs match this config, where each one continues, and who owns it.

Every run directory holds ``run.json`` (the run key, the keyed config, the MLflow run id) and, while a process
works in it, an exclusive lock on ``.lock``. The lock is how two processes never attach to one run, and how a
RUNNING run whose process died (kill -9) is told from a live one.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from src.config.errors import ConfigError
from src.policies.checkpoint_path import CheckpointError

log = logging.getLogger(__name__)

RUN_FILE = "run.json"  # in each run's output dir: what `resume` needs to find and continue it
LOCK_FILE = ".lock"
# Keys that do not change what a run computes, left out of the resume key.
_VOLATILE = ("paths", "resume", "ckpt_path", "threads", "hydra")


def keyed_config(cfg: DictConfig) -> dict:
    """Everything that determines the run's results, interpolations unresolved (output paths do not count)."""
    c = OmegaConf.to_container(cfg, resolve=False)
    for k in _VOLATILE:
        c.pop(k, None)
    if c.get("logger"):  # how a run is tracked is not what it computes
        for k in ("run_name", "register_model", "system_metrics", "log_model"):
            c["logger"].pop(k, None)
    (c.get("callbacks") or {}).pop("progress_bar", None)
    return c


def run_key(cfg: DictConfig) -> str:
    """A hash of `keyed_config` (used to match resumable runs)."""
    return hashlib.sha256(json.dumps(keyed_config(cfg), sort_keys=True, default=str).encode()).hexdigest()[:16]


def _flat(d, prefix: str = "") -> dict:
    if not isinstance(d, dict):
        return {prefix: d}
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}."))
    return {k.rstrip("."): v for k, v in out.items()}


def config_differences(old: dict, new: dict) -> list[str]:
    """The dotted keys whose values differ between two keyed configs, sorted."""
    a, b = _flat(old), _flat(new)
    return sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))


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


def _run_files(cfg: DictConfig) -> list[Path]:
    files = []
    for root in cfg.paths.resume_search_dirs:
        files += list(Path(root).glob(f"**/{RUN_FILE}")) if Path(root).is_dir() else []
    return sorted(files, key=lambda p: p.stat().st_mtime, reverse=True)


def _read_run_file(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):  # a damaged or half-copied run.json: not a run this process can continue
        log.warning("ignoring unreadable %s", path)
        return None


def _same_store(cfg: DictConfig, info: dict) -> bool:
    return cfg.get("logger") is not None and info.get("tracking_uri") in (None, cfg.logger.tracking_uri)


def _run_status(cfg: DictConfig, info: dict) -> str | None:
    """The MLflow status of the run.json's run in this config's store; None when it has no run there."""
    if not info.get("mlflow_run_id") or not _same_store(cfg, info):
        return None
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    try:
        return MlflowClient(cfg.logger.tracking_uri).get_run(info["mlflow_run_id"]).info.status
    except MlflowException as exc:
        if exc.error_code == "RESOURCE_DOES_NOT_EXIST":  # the run was deleted from the store
            return None
        raise


def mark_orphans_killed(cfg: DictConfig) -> list[str]:
    """Runs left RUNNING by a process that died (no one holds their lock) are marked KILLED; resume still
    accepts them. Returns their run ids."""
    if cfg.get("logger") is None:
        return []
    uri = str(cfg.logger.tracking_uri)
    if uri.startswith("sqlite:///") and not Path(uri.removeprefix("sqlite:///")).exists():
        return []  # no store yet, so no run in it (and no store is created here, outside the safe path)
    return [run_id for run_file in _run_files(cfg) if (run_id := mark_killed_if_orphaned(cfg, run_file.parent))]


def mark_killed_if_orphaned(cfg: DictConfig, run_dir: Path) -> str | None:
    """The run of ``run_dir`` marked KILLED if it is RUNNING and no process holds its lock; its id, or None."""
    from mlflow.tracking import MlflowClient

    info = _read_run_file(run_dir / RUN_FILE) if (run_dir / RUN_FILE).is_file() else None
    if info is None or _run_status(cfg, info) != "RUNNING" or RunDirLock(run_dir).is_held_elsewhere():
        return None
    MlflowClient(cfg.logger.tracking_uri).set_terminated(info["mlflow_run_id"], "KILLED")
    log.warning("MLflow run %s was left RUNNING by a dead process; marked KILLED", info["mlflow_run_id"])
    return info["mlflow_run_id"]


def find_resumable(cfg: DictConfig, key: str) -> Path:
    """The last.ckpt of the newest unfinished run with this run key, or a ConfigError."""
    for run_file in _run_files(cfg):
        info = _read_run_file(run_file)
        ckpt = run_file.parent / "checkpoints" / "last.ckpt"
        if info is None or info.get("run_key") != key or not ckpt.is_file():
            continue
        if cfg.get("logger") is not None and not _same_store(cfg, info):
            continue  # a run of another MLflow store: resuming it here would fail
        if _run_status(cfg, info) == "FINISHED":
            continue
        return ckpt
    raise ConfigError(
        f"resume=true: no unfinished run with this config under {list(cfg.paths.resume_search_dirs)}; "
        "pass ckpt_path=<.../checkpoints/last.ckpt> or drop resume"
    )


def check_checkpoint_run(ckpt: Path, cfg: DictConfig) -> None:
    """``ckpt_path=`` continues only a run of this same config that has not finished."""
    run_file = ckpt.parent.parent / RUN_FILE
    if not run_file.is_file():
        raise ConfigError(f"ckpt_path={str(ckpt)!r} is not in a train.py run directory (no {RUN_FILE} beside it)")
    info = _read_run_file(run_file)
    if info is None:
        raise ConfigError(f"ckpt_path={str(ckpt)!r}: its {RUN_FILE} is unreadable; start a new run")
    if cfg.get("logger") is not None and not _same_store(cfg, info):
        raise ConfigError(
            f"ckpt_path={str(ckpt)!r} belongs to a run in the MLflow store {info['tracking_uri']}, "
            f"not {cfg.logger.tracking_uri}; pass that logger.tracking_uri (or paths.mlruns_dir)"
        )
    if info.get("run_key") != run_key(cfg):
        diff = config_differences(info.get("config", {}), keyed_config(cfg)) if "config" in info else []
        named = ", ".join(diff[:8]) + (f" and {len(diff) - 8} more" if len(diff) > 8 else "") if diff else "the run key"
        raise ConfigError(
            f"ckpt_path={str(ckpt)!r} belongs to a run with another config (differs in {named}); "
            "pass the same overrides as that run, or start a new run without ckpt_path"
        )
    if _run_status(cfg, info) == "FINISHED":
        raise ConfigError(
            f"ckpt_path={str(ckpt)!r} belongs to MLflow run {info['mlflow_run_id']}, which is "
            "FINISHED; a finished run is never modified (start a new run instead)"
        )


def requeued_checkpoint(cfg: DictConfig) -> Path | None:
    """The job's own last.ckpt when SLURM runs it again (requeued or preempted: ``SLURM_RESTART_COUNT`` >= 1), so
    that it goes on in its run directory and MLflow run; None for a first start, or with resume or ckpt_path set."""
    if int(os.environ.get("SLURM_RESTART_COUNT") or 0) < 1 or cfg.get("resume") or cfg.get("ckpt_path"):
        return None
    ckpt = Path(cfg.paths.output_dir) / "checkpoints" / "last.ckpt"
    return ckpt if ckpt.is_file() and (ckpt.parent.parent / RUN_FILE).is_file() else None


def resume_target(cfg: DictConfig, check_checkpoint: Callable[[Path], None]) -> tuple[Path | None, str | None]:
    """(checkpoint to continue from, its MLflow run id) for resume=true or ckpt_path=..., else (None, None).
    ``check_checkpoint`` (the recipe's) raises `CheckpointError` for a file its run cannot continue from; the run id
    is the run directory's (`RUN_FILE`), whichever model the run trains."""
    if cfg.get("ckpt_path"):
        ckpt = Path(str(cfg.ckpt_path))
        if not ckpt.is_file():
            raise ConfigError(f"ckpt_path={str(cfg.ckpt_path)!r} does not exist; pass the path of a last.ckpt")
        check_checkpoint_run(ckpt, cfg)
    elif cfg.get("resume"):
        ckpt = find_resumable(cfg, run_key(cfg))
    else:
        return None, None
    try:
        check_checkpoint(ckpt)
    except CheckpointError as exc:
        raise ConfigError(f"ckpt_path: {exc}") from exc
    info = _read_run_file(ckpt.parent.parent / RUN_FILE) or {}
    return ckpt, info.get("mlflow_run_id")
