"""Resuming an interrupted training run: which runs match this config, and where each one continues.

A run directory's ``run.json`` and lock are `src.tracking.run_dirs`'.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path

from omegaconf import DictConfig, OmegaConf, open_dict

from src.config.errors import ConfigError
from src.policies.checkpoint_path import CheckpointError
from src.tracking.run_dirs import RUN_FILE, read_run_file, record_files, run_status, same_store

log = logging.getLogger(__name__)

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


def _run_files(cfg: DictConfig) -> list[Path]:
    return record_files(cfg, RUN_FILE)


def find_resumable(cfg: DictConfig, key: str) -> Path:
    """The last.ckpt of the newest unfinished run with this run key, or a ConfigError. A run killed before its first
    checkpoint (its MLflow run RUNNING or KILLED, no last.ckpt yet) has the path its last.ckpt would have: it goes on
    from the start, in its own directory and MLflow run."""
    for run_file in _run_files(cfg):
        info = read_run_file(run_file)
        ckpt = run_file.parent / "checkpoints" / "last.ckpt"
        if info is None or info.get("run_key") != key:
            continue
        if cfg.get("logger") is not None and not same_store(cfg, info):
            continue  # a run of another MLflow store: resuming it here would fail
        status = run_status(cfg, info)
        if status == "FINISHED" or (not ckpt.is_file() and status not in ("RUNNING", "KILLED")):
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
    info = read_run_file(run_file)
    if info is None:
        raise ConfigError(f"ckpt_path={str(ckpt)!r}: its {RUN_FILE} is unreadable; start a new run")
    if cfg.get("logger") is not None and not same_store(cfg, info):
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
    if run_status(cfg, info) == "FINISHED":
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
    return ckpt if (ckpt.parent.parent / RUN_FILE).is_file() else None  # no last.ckpt yet: from the start


def resume_target(cfg: DictConfig, check_checkpoint: Callable[[Path], None]) -> tuple[Path | None, str | None]:
    """(checkpoint to continue from, its MLflow run id) for a requeued SLURM job, resume=true or ckpt_path=..., else
    (None, None). A run killed before its first checkpoint gets the path its last.ckpt would have (not there yet):
    it goes on from the start, in its own directory and MLflow run. ``check_checkpoint`` (the model kind's) raises
    `CheckpointError` for a file its run cannot continue from; the run id is the run directory's (`RUN_FILE`),
    whichever model the run trains."""
    requeued = requeued_checkpoint(cfg)
    if requeued is not None and not requeued.is_file():  # requeued before its first checkpoint
        return requeued, (read_run_file(requeued.parent.parent / RUN_FILE) or {}).get("mlflow_run_id")
    if requeued is not None:  # SLURM runs this job again: it goes on from its own last checkpoint
        with open_dict(cfg):
            cfg.ckpt_path = str(requeued)
    if cfg.get("ckpt_path"):
        ckpt = Path(str(cfg.ckpt_path))
        if not ckpt.is_file():
            raise ConfigError(f"ckpt_path={str(cfg.ckpt_path)!r} does not exist; pass the path of a last.ckpt")
        check_checkpoint_run(ckpt, cfg)
    elif cfg.get("resume"):
        ckpt = find_resumable(cfg, run_key(cfg))
        if not ckpt.is_file():  # killed before its first checkpoint: from the start, into its own run
            info = read_run_file(ckpt.parent.parent / RUN_FILE) or {}
            return ckpt, info.get("mlflow_run_id")
    else:
        return None, None
    try:
        check_checkpoint(ckpt)
    except CheckpointError as exc:
        raise ConfigError(f"ckpt_path: {exc}") from exc
    info = read_run_file(ckpt.parent.parent / RUN_FILE) or {}
    return ckpt, info.get("mlflow_run_id")
