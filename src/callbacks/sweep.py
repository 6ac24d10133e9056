"""The Hydra callbacks of a sweep: the shared MLflow store made once before it, and a dead job's run marked KILLED."""

from __future__ import annotations

import logging
from pathlib import Path

from hydra.core.utils import JobReturn, JobStatus
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from src.tracking.store import ensure_experiment

log = logging.getLogger(__name__)


class PrepareMlflowStore(Callback):
    """Create the sqlite store and the experiment once, before any job: parallel jobs creating a
    fresh store race each other ("table already exists", "database is locked")."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        logger = config.get("logger")
        if logger is None or not logger.get("tracking_uri"):
            return
        exp_id = ensure_experiment(logger.tracking_uri, logger.experiment_name, logger.get("artifact_location"))
        log.info("MLflow experiment %r (id %s) ready at %s", logger.experiment_name, exp_id, logger.tracking_uri)


class MarkLostJobKilled(Callback):
    """``hydra/launcher=processes`` calls ``on_job_end`` in the sweep's own process for a job whose process died;
    its run, left RUNNING, is marked KILLED there (``resume=true`` continues it). In a job's own process, a failed
    job has already closed its run, and this finds nothing to mark."""

    def on_job_end(self, config: DictConfig, job_return: JobReturn, **kwargs) -> None:
        if job_return.status != JobStatus.FAILED or not job_return.working_dir or config.get("logger") is None:
            return
        from src.tracking.run_dirs import mark_killed_if_orphaned

        mark_killed_if_orphaned(config, Path(job_return.working_dir))
