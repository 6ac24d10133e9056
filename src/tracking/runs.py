"""The MLflow run lifecycle of `train.py` and `evaluate.py`: open (or reopen) a run with its tags and config,
close it FINISHED with everything a finished run promises, or KILLED / FAILED.

Imports nothing from the project but `src.tracking`: what only the project knows (how to log the planner as a
model, how to draw the sweep plots) comes in as a callable.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import tempfile
import traceback
from collections.abc import Callable, Iterable
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from src.tracking.datasets import log_splits
from src.tracking.figures import paper_figures
from src.tracking.store import ensure_experiment, run_tags

# logger.* keys that are train.py's, not the Lightning logger's.
LOGGER_EXTRAS = ("register_model", "system_metrics")
# Top-level keys left out of a run's params: they differ from machine to machine or run to run.
RUN_SPECIFIC_KEYS = ("paths", "hydra", "resume", "ckpt_path", "logger")
# Tags that identify a run and stay those of the command that started it when the run is resumed.
IDENTITY_TAGS = ("overrides", "command", "output_dir", "sweep_id", "sweep_job")
# The one name a run's best checkpoint has among its artifacts (``checkpoints/best.ckpt``).
BEST_CHECKPOINT = "best.ckpt"


def open_training_logger(cfg: DictConfig, run_id: str | None, out_dir: Path):
    """The MLflow logger of a training run, with the store and experiment created first (see `ensure_experiment`);
    None without ``cfg.logger``.

    A resumed run (``run_id``) is set RUNNING again and keeps the tags that identify it (its overrides, command
    and run directory); the resuming command is added as ``resumed_by``.
    """
    if cfg.get("logger") is None:
        return None
    ensure_experiment(cfg.logger.tracking_uri, cfg.logger.experiment_name, cfg.logger.artifact_location)
    tags = run_tags()
    tags.update(hydra_tags())
    tags["output_dir"] = str(out_dir)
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
            if k not in IDENTITY_TAGS:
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
    params["callbacks"] = {
        name: {k: v for k, v in (c or {}).items() if k != "dirpath"} if isinstance(c, dict) else c
        for name, c in callbacks.items()
    }
    return params


def log_config(logger, cfg: DictConfig) -> None:
    """`run_params` as flattened params, and the whole resolved config as ``config.yaml``."""
    resolved = OmegaConf.to_container(cfg, resolve=True)
    logger.log_hyperparams(run_params(resolved))
    logger.experiment.log_text(logger.run_id, OmegaConf.to_yaml(resolved), "config.yaml")


def close_failed_run(client, run_id: str, exc: BaseException, interrupted: bool) -> None:
    """KILLED for interruptions; FAILED with the traceback as an artifact for crashes."""
    if interrupted:
        client.set_terminated(run_id, "KILLED")
        return
    try:  # the artifact store may be what failed (a full disk, an unwritable root): the status still goes in
        client.log_text(run_id, "".join(traceback.format_exception(exc)), "traceback.txt")
    finally:
        client.set_terminated(run_id, "FAILED")


def finish_training_run(
    client,
    run_id: str,
    fit_seconds: float,
    datamodule,
    best: str,
    out_dir: Path,
    log_model: Callable[[Path], None],
    figures: bool = True,
    model_tag: str = "planner_model",
    model_name: str = "planner",
) -> None:
    """Everything a finished training run promises, then FINISHED: fit time, the data splits as datasets, the
    paper's figures (with ``figures``: the planner's), the best checkpoint, and the model ``log_model(best)`` logs
    (once: it is skipped when the run's ``model_tag`` tag says a killed earlier attempt already logged it). Each
    step is skipped when a killed earlier attempt already did it, so re-finishing adds nothing twice."""
    import logging

    run = client.get_run(run_id)
    if "time/fit_seconds" not in run.data.metrics:
        client.log_metric(run_id, "time/fit_seconds", fit_seconds)
    for split, status in datamodule.cache_status.items():
        client.set_tag(run_id, f"data.cache.{split}", status)
    log_splits(client, run_id, datamodule.datasets)
    try:
        if figures:
            paper_figures(client, run_id, out_dir / "figures", formats=("png",))
    except ValueError as exc:  # no validation history (e.g. trainer.limit_val_batches=0): nothing to draw
        logging.getLogger(__name__).warning("no paper figures: %s", exc)
    if best:
        log_file_as(client, run_id, Path(best), "checkpoints", BEST_CHECKPOINT)
        if model_tag not in run.data.tags:
            # A kill while the model was being logged leaves a logged model the tag never named: removed first,
            # so that the run ends with one.
            earlier = client.search_logged_models([run.info.experiment_id], filter_string=f"source_run_id = '{run_id}'")
            for model in earlier:
                if model.name == model_name:
                    client.delete_logged_model(model.model_id)
            log_model(Path(best))
    client.set_terminated(run_id, "FINISHED")


def log_file_as(client, run_id: str, path: Path, artifact_dir: str, name: str) -> None:
    """Log ``path`` as ``artifact_dir/name``. In a reused ``hydra.run.dir`` Lightning versions a new run's file
    (``best-v1.ckpt``) beside the earlier run's; each run still gets its own file, under the one name."""
    with tempfile.TemporaryDirectory() as d:
        named = Path(d) / name
        try:
            os.link(path, named)
        except OSError:  # another file system, or no hard links there
            shutil.copyfile(path, named)
        client.log_artifact(run_id, str(named), artifact_dir)


class SigtermInterrupts:
    """While active, SIGTERM raises KeyboardInterrupt in the main thread, so that a run is closed as KILLED as on
    Ctrl-C, unless ``deferred`` (inside ``trainer.fit``, whose own handler stops at the next batch). ``received``
    says whether one came; a process then exits 128 + 15.

    The raise can be lost: the handler runs at the next bytecode, which may be Python code called from C code that
    clears whatever error it meets (NumPy's lookup of an operand's special methods, as in ``array == IntEnum``, lost
    most of 2,000 in a tight loop). So the loops call `check` between their units
    of work, and a lost SIGTERM stops there."""

    deferred = False
    received = False

    def __enter__(self):
        self._previous = signal.signal(signal.SIGTERM, self._handle)
        return self

    def _handle(self, signum, frame):
        self.received = True
        if not self.deferred:
            raise KeyboardInterrupt("SIGTERM")

    def __exit__(self, *exc):
        signal.signal(signal.SIGTERM, self._previous)

    def check(self) -> None:
        """Interrupt now if a SIGTERM came: its own raise was lost, or this is the first point it may stop at."""
        if self.received:
            raise KeyboardInterrupt("SIGTERM")

    @contextlib.contextmanager
    def held(self):
        """A SIGTERM in the block interrupts at its end, so that what the block records stays together (a
        summary and its metrics)."""
        self.deferred = True
        try:
            yield
        finally:
            self.deferred = False
        self.check()


class EvaluationRun:
    """One evaluation's MLflow run, opened before its episodes: metrics are logged as each policy and sweep point
    finishes, so a run that dies keeps what it finished; the reports, then the plots, at the end (a figure that
    fails can never lose the numbers). Closed FINISHED, KILLED (SIGTERM, Ctrl-C) or FAILED."""

    def __init__(
        self, logger_cfg: DictConfig, tags: dict[str, str], params: dict[str, str], resume_run_id: str | None = None
    ):
        """A new run, or with ``resume_run_id`` that interrupted evaluation's run, RUNNING again."""
        from mlflow.tracking import MlflowClient

        exp_id = ensure_experiment(logger_cfg.tracking_uri, logger_cfg.experiment_name, logger_cfg.artifact_location)
        self.client = MlflowClient(logger_cfg.tracking_uri)
        if resume_run_id is not None:
            self.run_id = resume_run_id
            self.client.update_run(resume_run_id, status="RUNNING")
            return
        name = logger_cfg.get("run_name") or f"eval-{tags.get('env', 'run')}"
        run = self.client.create_run(exp_id, run_name=name, tags={**run_tags(), **tags})
        self.run_id = run.info.run_id
        try:
            for k, v in params.items():
                self.client.log_param(self.run_id, k, v[:6000])
        except BaseException:
            self.client.set_terminated(self.run_id, "FAILED")
            raise

    def log_metrics(self, metrics: dict[str, float], step: int = 0) -> None:
        for k, v in metrics.items():
            self.client.log_metric(self.run_id, k, v, step=step)

    def finish(self, artifacts: Iterable[Path], plots: Callable[[], list[Path]] | None, status: str = "FINISHED"):
        """The artifacts, then the plots ``plots()`` draws (none when interrupted), then ``status``; FAILED if
        any of it fails."""
        try:
            for path in artifacts:
                if path.exists():
                    self.client.log_artifact(self.run_id, str(path))
            for path in plots() if plots is not None else []:
                self.client.log_artifact(self.run_id, str(path))
            self.client.set_terminated(self.run_id, status)
        except BaseException:
            self.client.set_terminated(self.run_id, "FAILED")
            raise
