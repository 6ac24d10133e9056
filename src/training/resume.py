"""Resuming an interrupted training run: which runs match this config, and where each one continues."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from src.config.errors import ConfigError
from src.policies.checkpoint import CheckpointError, load_checkpoint, policy_spec

RUN_FILE = "run.json"  # in each run's output dir: what `resume` needs to find and continue it
# Keys that do not change what a run computes, left out of the resume key.
_VOLATILE = ("paths", "resume", "ckpt_path", "threads", "hydra")


def run_key(cfg: DictConfig) -> str:
    """A hash of everything that determines the run's results (used to match resumable runs).

    Interpolations stay unresolved, so output paths (which differ per invocation) do not count.
    """
    c = OmegaConf.to_container(cfg, resolve=False)
    for k in _VOLATILE:
        c.pop(k, None)
    if c.get("logger"):
        c["logger"].pop("run_name", None)
    (c.get("callbacks") or {}).pop("progress_bar", None)
    return hashlib.sha256(json.dumps(c, sort_keys=True, default=str).encode()).hexdigest()[:16]


def find_resumable(cfg: DictConfig, key: str) -> Path:
    """The last.ckpt of the newest unfinished run with this run key, or a ConfigError."""
    from mlflow.tracking import MlflowClient

    candidates = []
    for root in cfg.paths.resume_search_dirs:
        candidates += [p for p in Path(root).glob(f"**/{RUN_FILE}")] if Path(root).is_dir() else []
    for run_file in sorted(candidates, key=lambda p: p.stat().st_mtime, reverse=True):
        info = json.loads(run_file.read_text())
        ckpt = run_file.parent / "checkpoints" / "last.ckpt"
        if info.get("run_key") != key or not ckpt.is_file():
            continue
        if info.get("mlflow_run_id") and cfg.get("logger") is not None:
            status = MlflowClient(cfg.logger.tracking_uri).get_run(info["mlflow_run_id"]).info.status
            if status == "FINISHED":
                continue
        return ckpt
    raise ConfigError(
        f"resume=true: no unfinished run with this config under {list(cfg.paths.resume_search_dirs)}; "
        "pass ckpt_path=<.../checkpoints/last.ckpt> or drop resume"
    )


def resume_target(cfg: DictConfig) -> tuple[Path | None, str | None]:
    """(checkpoint to continue from, its MLflow run id) for resume=true or ckpt_path=..., else (None, None)."""
    if cfg.get("ckpt_path"):
        ckpt = Path(str(cfg.ckpt_path))
        if not ckpt.is_file():
            raise ConfigError(f"ckpt_path={str(cfg.ckpt_path)!r} does not exist; pass the path of a last.ckpt")
    elif cfg.get("resume"):
        ckpt = find_resumable(cfg, run_key(cfg))
    else:
        return None, None
    try:
        meta = policy_spec(load_checkpoint(ckpt))
    except CheckpointError as exc:
        raise ConfigError(f"ckpt_path: {exc}") from exc
    return ckpt, meta.get("mlflow_run_id")
