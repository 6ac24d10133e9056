"""The Hydra callback that marks a dead sweep job's MLflow run KILLED as soon as the sweep sees it die."""

from __future__ import annotations

from pathlib import Path

from hydra.core.utils import JobReturn, JobStatus
from hydra.experimental.callback import Callback
from omegaconf import DictConfig


class MarkLostJobKilled(Callback):
    """``hydra/launcher=processes`` calls ``on_job_end`` in the sweep's own process for a job whose process died;
    its run, left RUNNING, is marked KILLED there (``resume=true`` continues it). In a job's own process, a failed
    job has already closed its run, and this finds nothing to mark."""

    def on_job_end(self, config: DictConfig, job_return: JobReturn, **kwargs) -> None:
        if job_return.status != JobStatus.FAILED or not job_return.working_dir or config.get("logger") is None:
            return
        # Here, not at the top: this module is loaded by every train.py, and resume loads torch.
        from src.training.resume import mark_killed_if_orphaned

        mark_killed_if_orphaned(config, Path(job_return.working_dir))
