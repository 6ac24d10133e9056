"""Hydra callbacks: prepare the shared MLflow store in the parent process before a sweep starts."""

from __future__ import annotations

import logging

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
