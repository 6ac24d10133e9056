"""The training run behind ``train.py``: config -> data -> model -> Trainer -> MLflow."""

from __future__ import annotations

import json
import logging
import os
import signal
import time
import traceback
from pathlib import Path

import hydra
import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from src.tracking.store import ensure_experiment, run_tags
from src.training.resume import RUN_FILE, resume_target, run_key
from src.training.validation import validate_train_config

log = logging.getLogger(__name__)


def set_threads(threads: int | None) -> int:
    n = threads or os.cpu_count() or 1
    torch.set_num_threads(n)
    return n


def build_logger(cfg: DictConfig, run_id: str | None):
    """The MLflow logger, with the store and experiment created first (see `ensure_experiment`)."""
    if cfg.get("logger") is None:
        return None
    ensure_experiment(cfg.logger.tracking_uri, cfg.logger.experiment_name, cfg.logger.artifact_location)
    tags = run_tags()
    tags.update(hydra_tags())
    logger = hydra.utils.instantiate(cfg.logger, tags=tags, run_id=run_id, _convert_="all")
    if run_id is not None:
        logger.experiment.update_run(run_id, status="RUNNING")
        for k, v in tags.items():
            logger.experiment.set_tag(run_id, k, v)
    return logger


def hydra_tags() -> dict[str, str]:
    """Overrides and, in multirun, the sweep id and job number (empty outside a Hydra app)."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return {}
    hc = HydraConfig.get()
    tags = {"overrides": " ".join(hc.overrides.task) or "(none)"}
    if str(hc.mode) == "RunMode.MULTIRUN":
        tags["sweep_id"] = os.path.basename(os.path.normpath(hc.sweep.dir))
        tags["sweep_job"] = str(hc.job.num)
    return tags


def log_config(logger, cfg: DictConfig) -> None:
    """The resolved config as flattened params and as ``config.yaml``."""
    resolved = OmegaConf.to_container(cfg, resolve=True)
    logger.log_hyperparams(resolved)
    logger.experiment.log_text(logger.run_id, OmegaConf.to_yaml(resolved), "config.yaml")


class _SigtermOutsideFit:
    """SIGTERM outside ``trainer.fit`` (data generation, testing) raises KeyboardInterrupt, so the run
    is closed as KILLED. Inside fit, Lightning's own handler stops cleanly at the next batch."""

    in_fit = False

    def __enter__(self):
        self._previous = signal.signal(signal.SIGTERM, self._handle)
        return self

    def _handle(self, signum, frame):
        if not self.in_fit:
            raise KeyboardInterrupt("SIGTERM")

    def __exit__(self, *exc):
        signal.signal(signal.SIGTERM, self._previous)


def build_model(cfg: DictConfig, encoder):
    """The LightningModule: the network sized to the encoder and grid, its optimizer and scheduler factories."""
    net_config = OmegaConf.to_container(cfg.model.net, resolve=True)
    net_config.update(input_size=encoder.input_size, grid_size=cfg.data.grid_size)
    net = hydra.utils.instantiate(net_config)
    # Stored in the checkpoint without _target_, so that instantiate leaves it a plain dict.
    net_config["target"] = net_config.pop("_target_")
    # scheduler=none is an empty node: no scheduler, a constant learning rate.
    scheduler = hydra.utils.instantiate(cfg.scheduler) if cfg.get("scheduler") else None
    return hydra.utils.instantiate(cfg.model, net=net, scheduler=scheduler, encoder_config=encoder.config(),
                                   net_config=net_config, _convert_="all")  # fmt: skip


def run_training(cfg: DictConfig) -> dict[str, float]:
    """Validate, then data -> model -> Trainer -> fit -> test -> MLflow; return the final metrics.

    Everything that can be wrong with the config is checked before any data or run exists. A resumed run
    continues in its own directory and MLflow run, so it ends with one last.ckpt, one best.ckpt and one
    metric history, as an uninterrupted run would.
    """
    validate_train_config(cfg)
    resume_ckpt, resume_run_id = resume_target(cfg)
    key = run_key(cfg)
    threads = set_threads(cfg.get("threads"))
    # Seeds data order, weights and dropout: a seed fixes every metric (tests/test_golden.py).
    L.seed_everything(cfg.seed, workers=True)

    out_dir = Path(cfg.paths.output_dir)
    if resume_ckpt is not None:
        # Continue in the interrupted run's own directory, so last.ckpt and best.ckpt stay one file each.
        out_dir = resume_ckpt.parent.parent
        with open_dict(cfg):
            cfg.trainer.default_root_dir = str(out_dir)
            for name in ("model_checkpoint", "last_checkpoint"):
                if cfg.get("callbacks") and cfg.callbacks.get(name):
                    cfg.callbacks[name].dirpath = str(resume_ckpt.parent)
        log.info("resuming %s (MLflow run %s)", resume_ckpt, resume_run_id)

    encoder = hydra.utils.instantiate(cfg.encoding)
    datamodule = hydra.utils.instantiate(cfg.data, encoder=encoder)
    model = build_model(cfg, encoder)

    logger = build_logger(cfg, resume_run_id)
    callbacks = [hydra.utils.instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
    trainer: L.Trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=logger or False)

    if logger is not None:
        if resume_run_id is None:  # a resumed run already has its params; MLflow refuses to change them
            log_config(logger, cfg)
            logger.log_hyperparams({"runtime/threads": threads})
        out_dir.mkdir(parents=True, exist_ok=True)
        # run.json is how resume=true finds this run again; written atomically so a kill never leaves half of it.
        info = {"run_key": key, "mlflow_run_id": logger.run_id, "tracking_uri": cfg.logger.tracking_uri}
        tmp = out_dir / f".{RUN_FILE}.tmp"
        tmp.write_text(json.dumps(info))
        os.replace(tmp, out_dir / RUN_FILE)

    with _SigtermOutsideFit() as sigterm:
        try:
            return _fit_and_test(cfg, trainer, model, datamodule, logger, resume_ckpt, sigterm)
        except BaseException as exc:
            if logger is not None:
                _close_failed_run(logger, exc)
            if isinstance(exc, SystemExit) and exc.code in (None, 0):
                # Lightning's SIGTERMException is a SystemExit with no code: exit 128 + SIGTERM instead.
                raise SystemExit(128 + signal.SIGTERM) from exc
            raise


def _close_failed_run(logger, exc: BaseException) -> None:
    """KILLED for interruptions; FAILED with the traceback as an artifact for crashes."""
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    client, run_id = logger.experiment, logger.run_id
    interrupted = isinstance(exc, KeyboardInterrupt | SIGTERMException) or (
        isinstance(exc, SystemExit) and exc.code not in (0, None)
    )
    if interrupted:
        client.set_terminated(run_id, "KILLED")
        return
    client.log_text(run_id, "".join(traceback.format_exception(exc)), "traceback.txt")
    client.set_terminated(run_id, "FAILED")


def _fit_and_test(cfg, trainer, model, datamodule, logger, resume_ckpt, sigterm) -> dict[str, float]:
    """Fit, test the best checkpoint on the test and long splits, upload it, and close the run FINISHED."""
    start = time.perf_counter()
    sigterm.in_fit = True
    try:
        trainer.fit(model, datamodule=datamodule, ckpt_path=str(resume_ckpt) if resume_ckpt else None)
    finally:
        sigterm.in_fit = False
    fit_seconds = time.perf_counter() - start
    if trainer.interrupted:
        raise KeyboardInterrupt("training was interrupted")
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    metrics["time/fit_seconds"] = fit_seconds

    best = trainer.checkpoint_callback.best_model_path if trainer.checkpoint_callback else ""
    if cfg.get("test") and not trainer.fast_dev_run:
        results = trainer.test(model, datamodule=datamodule, ckpt_path=best or None, verbose=False)
        for r in results:
            metrics.update({k: float(v) for k, v in r.items()})
    if trainer.checkpoint_callback:
        # Named after what the checkpoint callback monitored: val/action_acc, or rollout/success_rate.
        monitor = trainer.checkpoint_callback.monitor or "none"
        metrics[f"best/{monitor.replace('/', '_')}"] = float(trainer.checkpoint_callback.best_model_score or 0.0)

    if logger is not None:
        client, run_id = logger.experiment, logger.run_id
        client.log_metric(run_id, "time/fit_seconds", fit_seconds)
        if best:
            client.log_artifact(run_id, best, "checkpoints")
        for split, status in datamodule.cache_status.items():
            client.set_tag(run_id, f"data.cache.{split}", status)
        client.set_terminated(run_id, "FINISHED")
        metrics["run_id"] = run_id
    log.info("metrics: %s", {k: v for k, v in metrics.items() if k.split("/")[0] in ("val", "test", "long")})
    return metrics
