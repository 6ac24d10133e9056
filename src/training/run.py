"""The training run behind ``train.py``: config -> data -> model -> Trainer -> MLflow."""

from __future__ import annotations

import json
import logging
import os
import signal
import traceback
from pathlib import Path

import hydra
import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from src.config.errors import ConfigError
from src.tracking.datasets import log_splits
from src.tracking.figures import paper_figures
from src.tracking.store import ensure_experiment, run_tags, start_system_metrics
from src.training.callbacks import FitTimer
from src.training.resume import RUN_FILE, RunDirLock, keyed_config, mark_orphans_killed, resume_target, run_key
from src.training.validation import validate_train_config

log = logging.getLogger(__name__)

LOGGER_EXTRAS = ("register_model", "system_metrics")
RUN_SPECIFIC_KEYS = ("paths", "hydra", "resume", "ckpt_path", "logger")


def set_threads(threads: int | None) -> int:
    n = threads or os.cpu_count() or 1
    torch.set_num_threads(n)
    return n


def build_logger(cfg: DictConfig, run_id: str | None, out_dir: Path):
    """The MLflow logger, with the store and experiment created first (see `ensure_experiment`).

    A resumed run keeps the tags that identify it (its overrides, command and run directory); the resuming
    command is added as ``resumed_by``.
    """
    if cfg.get("logger") is None:
        return None
    ensure_experiment(cfg.logger.tracking_uri, cfg.logger.experiment_name, cfg.logger.artifact_location)
    tags = run_tags()
    tags.update(hydra_tags())
    tags["output_dir"] = str(out_dir)
    # register_model and system_metrics are train.py's, not the Lightning logger's.
    logger_cfg = OmegaConf.to_container(cfg.logger, resolve=True)
    logger_cls = hydra.utils.get_class(logger_cfg.pop("_target_"))
    # Built directly, not through hydra.utils.instantiate: that would parse the tags (the command line)
    # and a run name again as OmegaConf, so a literal "${seed}" in an override would fail to resolve.
    kwargs = {k: v for k, v in logger_cfg.items() if k not in LOGGER_EXTRAS}
    tags = {**(kwargs.pop("tags", None) or {}), **tags}  # a user's +logger.tags.<key>=<value>, then ours
    logger = logger_cls(**kwargs, tags=tags, run_id=run_id)
    if run_id is not None:
        logger.experiment.update_run(run_id, status="RUNNING")
        for k, v in tags.items():
            if k not in ("overrides", "command", "output_dir", "sweep_id", "sweep_job"):
                logger.experiment.set_tag(run_id, k, v)
        logger.experiment.set_tag(run_id, "resumed_by", tags["command"])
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


def run_params(resolved: dict) -> dict:
    """The config as params, without what differs from machine to machine or run to run (paths, output and
    cache dirs, resume flags, the tracking settings): those stay in ``config.yaml``, so that the MLflow UI's
    "show diff only" over a sweep shows the swept keys."""
    params = {k: v for k, v in resolved.items() if k not in RUN_SPECIFIC_KEYS}
    params["trainer"] = {k: v for k, v in (params.get("trainer") or {}).items() if k != "default_root_dir"}
    params["data"] = {k: v for k, v in (params.get("data") or {}).items() if k != "cache_dir"}
    callbacks = params.get("callbacks") or {}
    params["callbacks"] = {name: {k: v for k, v in (c or {}).items() if k != "dirpath"} if isinstance(c, dict) else c
                           for name, c in callbacks.items()}  # fmt: skip
    return params


def log_config(logger, cfg: DictConfig) -> None:
    """`run_params` as flattened params, and the whole resolved config as ``config.yaml``."""
    resolved = OmegaConf.to_container(cfg, resolve=True)
    logger.log_hyperparams(run_params(resolved))
    logger.experiment.log_text(logger.run_id, OmegaConf.to_yaml(resolved), "config.yaml")


class _SigtermOutsideFit:
    """SIGTERM outside ``trainer.fit`` (data generation, testing) raises KeyboardInterrupt, so the run
    is closed as KILLED. Inside fit, Lightning's own handler stops cleanly at the next batch."""

    in_fit = False
    received = False

    def __enter__(self):
        self._previous = signal.signal(signal.SIGTERM, self._handle)
        return self

    def _handle(self, signum, frame):
        self.received = True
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
                                   net_config=net_config, steps_per_batch=cfg.data.steps_per_batch,
                                   _convert_="all")  # fmt: skip


def run_training(cfg: DictConfig) -> dict[str, float]:
    """Validate, then data -> model -> Trainer -> fit -> test -> MLflow; return the final metrics.

    Everything that can be wrong with the config is checked before any data or run exists. A resumed run
    continues in its own directory and MLflow run, so it ends with one last.ckpt, one best.ckpt and one
    metric history, as an uninterrupted run would. The MLflow run is FINISHED only once the test metrics and
    the best checkpoint are in it; a kill before that leaves it resumable.
    """
    validate_train_config(cfg)
    with _SigtermOutsideFit() as sigterm:
        try:
            return _run(cfg, sigterm)
        except (KeyboardInterrupt, SystemExit) as exc:
            # Lightning turns an interrupt in its test loop into exit(1); a SIGTERM exits 128 + 15 wherever it lands.
            if sigterm.received:
                raise SystemExit(128 + signal.SIGTERM) from exc
            raise


def _run(cfg: DictConfig, sigterm: _SigtermOutsideFit) -> dict[str, float]:
    resume_ckpt, resume_run_id = resume_target(cfg)
    mark_orphans_killed(cfg)
    key, keyed = run_key(cfg), keyed_config(cfg)  # before the resume below points the callbacks at its dirs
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
    # One process per run directory: a second resume of the same run would log every epoch twice.
    lock = RunDirLock(out_dir)
    if not lock.acquire():
        raise ConfigError(f"run directory {out_dir} is in use by another train.py (pid {lock.owner()}); "
                          "wait for it to end, or start a new run")  # fmt: skip
    try:
        encoder = hydra.utils.instantiate(cfg.encoding)
        datamodule = hydra.utils.instantiate(cfg.data, encoder=encoder)
        model = build_model(cfg, encoder)

        logger = build_logger(cfg, resume_run_id, out_dir)
        fit_timer = FitTimer()
        callbacks = [hydra.utils.instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
        trainer: L.Trainer = hydra.utils.instantiate(cfg.trainer, callbacks=[*callbacks, fit_timer],
                                                     logger=logger or False)  # fmt: skip
        if logger is not None and resume_run_id is None:  # a resumed run has its params; MLflow refuses changes
            log_config(logger, cfg)
            logger.log_hyperparams({"runtime/threads": threads})
        # run.json is how resume=true and ckpt_path= find and check this run; written atomically.
        info = {"run_key": key, "config": keyed, "mlflow_run_id": logger.run_id if logger else None,
                "tracking_uri": cfg.logger.tracking_uri if logger else None}  # fmt: skip
        tmp = out_dir / f".{RUN_FILE}.tmp"
        tmp.write_text(json.dumps(info, default=str))
        os.replace(tmp, out_dir / RUN_FILE)
        monitor = None
        if logger is not None and cfg.logger.get("system_metrics"):
            monitor = start_system_metrics(logger.run_id, cfg.logger.tracking_uri, resumed=resume_run_id is not None)
        try:
            return _fit_and_test(cfg, trainer, model, datamodule, logger, resume_ckpt, sigterm, fit_timer, monitor)
        except BaseException as exc:
            if monitor is not None:
                monitor.finish()
            if logger is not None:
                _close_failed_run(logger, exc)
            if isinstance(exc, SystemExit) and exc.code in (None, 0):
                # Lightning's SIGTERMException is a SystemExit with no code: exit 128 + SIGTERM instead.
                raise SystemExit(128 + signal.SIGTERM) from exc
            raise
    finally:
        lock.release()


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


def _fit_and_test(cfg, trainer, model, datamodule, logger, resume_ckpt, sigterm, fit_timer, monitor) -> dict:
    """Fit, test the best checkpoint on the test and long splits, upload it, and close the run FINISHED.

    A resumed run whose epochs were all done (killed while testing) fits nothing and goes straight to the test.
    """
    sigterm.in_fit = True
    try:
        trainer.fit(model, datamodule=datamodule, ckpt_path=str(resume_ckpt) if resume_ckpt else None)
    finally:
        sigterm.in_fit = False
    fit_seconds = fit_timer.seconds  # this process's share plus what the interrupted ones spent
    if trainer.interrupted:
        raise KeyboardInterrupt("training was interrupted")
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    if logger is not None and resume_ckpt is not None:
        # A run killed after its last epoch fits nothing here: its val/rollout values are the run's own.
        logged = logger.experiment.get_run(logger.run_id).data.metrics
        metrics = {
            **{k: v for k, v in logged.items() if k.startswith(("val/", "rollout/", "time/to_target"))},
            **metrics,
        }
    metrics["time/fit_seconds"] = fit_seconds

    best = trainer.checkpoint_callback.best_model_path if trainer.checkpoint_callback else ""
    if cfg.get("test") and not trainer.fast_dev_run:
        results = trainer.test(model, datamodule=datamodule, ckpt_path=best or None, verbose=False)
        for r in results:
            metrics.update({k: float(v) for k, v in r.items()})
    if trainer.checkpoint_callback:
        # Named after what the checkpoint callback monitored: val/action_acc, or rollout/success_rate.
        monitored = trainer.checkpoint_callback.monitor or "none"
        metrics[f"best/{monitored.replace('/', '_')}"] = float(trainer.checkpoint_callback.best_model_score or 0.0)

    if monitor is not None:
        monitor.finish()  # its last samples land before the run is closed
    if logger is not None:
        finish_run(cfg, logger, datamodule, best, metrics, Path(trainer.default_root_dir))
        metrics["run_id"] = logger.run_id
    log.info("metrics: %s", {k: v for k, v in metrics.items() if k.split("/")[0] in ("val", "test", "long")})
    return metrics


def finish_run(cfg: DictConfig, logger, datamodule, best: str, metrics: dict, out_dir: Path) -> None:
    """Everything a finished run promises, then FINISHED: fit time, the best checkpoint, the data splits as
    datasets, the paper's figures, and the planner as an MLflow model (registered if logger.register_model).
    Each step is skipped when a killed earlier attempt already did it, so re-finishing adds nothing twice."""
    client, run_id = logger.experiment, logger.run_id
    run = client.get_run(run_id)
    if "time/fit_seconds" not in run.data.metrics:
        client.log_metric(run_id, "time/fit_seconds", metrics["time/fit_seconds"])
    for split, status in datamodule.cache_status.items():
        client.set_tag(run_id, f"data.cache.{split}", status)
    log_splits(client, run_id, datamodule.datasets)
    try:
        paper_figures(client, run_id, out_dir / "figures", formats=("png",))
    except ValueError as exc:  # no validation history (e.g. trainer.limit_val_batches=0): nothing to draw
        log.warning("no paper figures: %s", exc)
    if best:
        client.log_artifact(run_id, best, "checkpoints")
        if "planner_model" not in run.data.tags:
            log_model(cfg, run_id, Path(best), metrics)  # ends the run FINISHED (MLflow's fluent run context)
    client.set_terminated(run_id, "FINISHED")


def log_model(cfg: DictConfig, run_id: str, best: Path, metrics: dict) -> None:
    """The planner as the run's pyfunc model; with ``logger.register_model=<name>``, a new version of that
    registered model, tagged with the val metrics and the closed-loop success it was selected on."""
    import mlflow

    from src import REPO_ROOT
    from src.policies.serving import log_planner_model

    name = cfg.logger.get("register_model")
    mlflow.set_tracking_uri(cfg.logger.tracking_uri)
    mlflow.set_registry_uri(cfg.logger.tracking_uri)
    client = mlflow.MlflowClient(cfg.logger.tracking_uri, registry_uri=cfg.logger.tracking_uri)
    # The fluent run context is how MLflow 3 links a logged model to its run; leaving it marks the run
    # FINISHED, so everything else happens inside it.
    with mlflow.start_run(run_id=run_id):
        info = log_planner_model(best, REPO_ROOT / "src", registered_model_name=name)
        if name and info.registered_model_version is not None:
            for key, value in metrics.items():
                if key.startswith(("val/", "rollout/", "test/", "long/")):
                    client.set_model_version_tag(name, str(info.registered_model_version), key, f"{value:.6g}")
        client.set_tag(run_id, "planner_model", info.model_uri)
