"""The training run behind ``train.py`` and ``train_perception.py``: config -> data -> model -> Trainer -> MLflow.

`train_command` is what an entry point's ``main`` calls; `run_training` is what it runs, and what the tests and
``bench/`` call in-process. Light to import: Lightning, torch and MLflow load after the start-up checks, so a bad
value fails at once.
"""

from __future__ import annotations

import logging
import signal
import sys
from pathlib import Path

from omegaconf import DictConfig, open_dict

from src.config.cores import usable_cores
from src.config.errors import ConfigError, exit_on_config_error
from src.training.model_kinds import PLANNER, ModelKind
from src.training.resume import keyed_config, resume_target, run_key

log = logging.getLogger(__name__)


def set_threads(threads: int | None) -> int:
    import torch

    n = threads or usable_cores()
    torch.set_num_threads(n)
    return n


def train_command(cfg: DictConfig, kind: ModelKind = PLANNER) -> float | None:
    """`run_training` as a command runs it: a user's bad value is one line and exit status 2; a tracking server that
    stopped answering, a full disk, or a training process killed by a signal, one line and exit status 1 (not the user's
    mistake). Returns the value an optimising sweeper maximises (``optimized_metric``), or None."""
    from src.tracking.store import TrackingServerUnavailable

    try:
        metrics = exit_on_config_error(run_training, cfg, kind)
    except (TrackingServerUnavailable, NoSpace) as err:  # nothing to add to the line
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    except Exception as exc:
        lost = killed_worker(exc)
        if lost is None:
            raise
        print(f"error: {lost}; the run is KILLED: rerun the same command with resume=true", file=sys.stderr)
        sys.exit(1)
    objective = cfg.get("optimized_metric")
    return metrics.get(objective) if objective else None


def run_training(cfg: DictConfig, kind: ModelKind = PLANNER) -> dict[str, float]:
    """Check, then data -> model -> Trainer -> fit -> test -> MLflow; return the final metrics.

    Everything that can be wrong with the config is checked before any data or run exists, and before Lightning
    loads. A resumed run (``resume=true``, ``ckpt_path=``, a requeued SLURM job) continues in its own directory and
    MLflow run, so it ends with one last.ckpt, one best.ckpt and one metric history, as an uninterrupted run would.
    The MLflow run is FINISHED only once the test metrics and the best checkpoint are in it; a kill before that
    leaves it resumable. A tracking server that stops answering raises `TrackingServerUnavailable`.
    """
    kind.check(cfg)
    resume_ckpt, resume_run_id = resume_target(cfg, kind.check_checkpoint)
    from src.tracking.runs import SigtermInterrupts
    from src.tracking.store import (
        TrackingServerUnavailable,
        bound_http_retries,
        check_server_answers,
        server_unavailable,
    )

    tracking_uri = cfg.logger.tracking_uri if cfg.get("logger") else None
    bound_http_retries(tracking_uri)
    check_server_answers(tracking_uri)  # a server that never answers: one line now, not after MLflow's retries
    try:
        with SigtermInterrupts() as sigterm:
            try:
                return _run(cfg, sigterm, kind, resume_ckpt, resume_run_id)
            except (KeyboardInterrupt, SystemExit) as exc:
                # Lightning turns an interrupt in its test loop into exit(1); a SIGTERM exits 128 + 15 wherever it lands.
                if sigterm.received:
                    raise SystemExit(128 + signal.SIGTERM) from exc
                raise
    except (TrackingServerUnavailable, NoSpace):
        raise
    except Exception as exc:
        gone = server_unavailable(exc, tracking_uri, run_started=resume_run_id is not None)
        if gone is not None:
            raise gone from exc
        full = no_space(exc)
        if full is not None:  # before the run existed (the data cache, the run directory)
            raise NoSpace(f"{full}; no run was started: free some space, then rerun the same command") from exc
        raise


def _run(cfg: DictConfig, sigterm, kind: ModelKind, resume_ckpt: Path | None, resume_run_id: str | None) -> dict:
    import hydra
    import lightning as L

    from src.callbacks.lifecycle import EndQuietlyWhenAPeerIsGone, EndWithParentProcess
    from src.callbacks.timing import FitTimer
    from src.tracking.run_dirs import RunDirLock, mark_orphans_killed, write_run_file
    from src.tracking.runs import close_failed_run, log_config, open_training_logger
    from src.tracking.store import server_gone, server_unavailable, start_system_metrics

    check_trainer_arguments(cfg)
    mark_orphans_killed(cfg)
    key, keyed = run_key(cfg), keyed_config(cfg)  # before the resume below points the callbacks at its dirs
    threads = set_threads(cfg.get("threads"))
    # Seeds data order, weights and dropout: a seed fixes every metric (tests/test_golden.py).
    L.seed_everything(cfg.seed, workers=True, verbose=False)  # its INFO line would precede a data error's one line
    log.info("seed %d", cfg.seed)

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
        raise ConfigError(
            f"run directory {out_dir} is in use by another train.py (pid {lock.owner()}); "
            "wait for it to end, or start a new run"
        )
    try:
        datamodule, model = kind.build(cfg)
        datamodule.setup()  # data generated or read, and checked, before any MLflow run exists

        logger = open_training_logger(cfg, resume_run_id, out_dir)
        monitor = None
        try:  # from here on the MLflow run exists: whatever fails closes it FAILED (or KILLED)
            fit_timer = FitTimer()
            callbacks = [hydra.utils.instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
            trainer: L.Trainer = hydra.utils.instantiate(
                cfg.trainer,
                callbacks=[*callbacks, fit_timer, EndWithParentProcess(), EndQuietlyWhenAPeerIsGone()],
                logger=logger or False,
            )
            if logger is not None and resume_run_id is None:  # a resumed run has its params; MLflow refuses changes
                log_config(logger, cfg)
                logger.log_hyperparams({"runtime/threads": threads})
            # run.json is how resume=true and ckpt_path= find and check this run.
            info = {
                "run_key": key,
                "config": keyed,
                "mlflow_run_id": logger.run_id if logger else None,
                "tracking_uri": cfg.logger.tracking_uri if logger else None,
            }
            write_run_file(out_dir, info)
            if logger is not None and cfg.logger.get("system_metrics"):
                monitor = start_system_metrics(
                    logger.run_id, cfg.logger.tracking_uri, resumed=resume_run_id is not None
                )
            return _fit_and_test(
                cfg, trainer, model, datamodule, logger, resume_ckpt, sigterm, fit_timer, monitor, kind
            )
        except BaseException as exc:
            if monitor is not None:
                monitor.finish()
            uri = cfg.logger.tracking_uri if logger is not None else None
            # Not to a server that is gone: each closing request would wait out its retries before failing too.
            if logger is not None and not server_gone(exc, uri):
                try:
                    close_failed_run(logger.experiment, logger.run_id, exc, interrupted(exc))
                except Exception as closing:  # a server that fails its requests fails this one too
                    if server_unavailable(closing, uri) is None:
                        raise
            failing = server_unavailable(exc, uri) if isinstance(exc, Exception) else None
            if failing is not None:  # the run exists: the line says to resume it
                raise failing from exc
            full = no_space(exc)
            if full is not None:
                raise NoSpace(
                    f"{full}; the run is KILLED and keeps what it wrote: free some space, then rerun the same command "
                    "with resume=true"
                ) from exc
            if isinstance(exc, SystemExit) and exc.code in (None, 0):
                # Lightning's SIGTERMException is a SystemExit with no code: exit 128 + SIGTERM instead.
                raise SystemExit(128 + signal.SIGTERM) from exc
            raise
    finally:
        lock.release()


def check_trainer_arguments(cfg: DictConfig) -> None:
    """Every ``trainer.*`` key an argument of Lightning's Trainer (``+trainer.max_epoch=3`` would otherwise fail in
    its constructor, after the data): checked once Lightning is loaded, before any data or run exists."""
    import difflib
    import inspect

    import lightning as L

    if cfg.trainer.get("_target_") != "lightning.pytorch.Trainer":
        return
    allowed = [p for p in inspect.signature(L.Trainer.__init__).parameters if p != "self"]
    for key in cfg.trainer:
        if not key.startswith("_") and key not in allowed:
            near = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
            hint = f"; did you mean trainer.{near[0]}?" if near else ""
            raise ConfigError(
                f"trainer.{key}={cfg.trainer[key]!r} is not allowed: Lightning's Trainer takes no argument {key}{hint}"
            )


def interrupted(exc: BaseException) -> bool:
    """Whether ``exc`` ends a run as KILLED (Ctrl-C, SIGTERM, a non-zero exit, a training process killed by a signal,
    a full disk: resumable) rather than FAILED."""
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    return (
        isinstance(exc, KeyboardInterrupt | SIGTERMException)
        or (isinstance(exc, SystemExit) and exc.code not in (0, None))
        or killed_worker(exc) is not None
        or no_space(exc) is not None  # what it wrote is kept: it resumes once there is space
    )


class NoSpace(RuntimeError):
    """The disk filled up; ``str()`` is the one line the user gets, saying whether there is a run to resume."""


def no_space(exc: BaseException) -> str | None:
    """For a write that found the disk (or the quota) full anywhere in ``exc``'s chain: what could not be written."""
    import errno

    seen, e = set(), exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
            return f"no space left on the device writing {e.filename}" if e.filename else "no space left on the device"
        e = e.__cause__ or e.__context__
    return None


def killed_worker(exc: BaseException) -> str | None:
    """For a spawned training process (``ddp_spawn``) killed by a signal: which one and how, else None."""
    from torch.multiprocessing import ProcessExitedException

    seen, e = set(), exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, ProcessExitedException) and e.signal_name:
            return f"training process {e.error_index} (pid {e.error_pid}) was killed by signal {e.signal_name}"
        e = e.__cause__ or e.__context__
    return None


def _fit_and_test(cfg, trainer, model, datamodule, logger, resume_ckpt, sigterm, fit_timer, monitor, kind) -> dict:
    """Fit, test the best checkpoint on the test and long splits, upload it, and close the run FINISHED.

    A resumed run whose epochs were all done (killed while testing) fits nothing and goes straight to the test.
    """
    from src.callbacks.timing import FIT_SECONDS
    from src.tracking.runs import finish_training_run

    sigterm.check()  # a SIGTERM whose raise was lost in what ran before (SigtermInterrupts)
    sigterm.deferred = True  # inside fit, Lightning's own handler stops cleanly at the next batch
    try:
        start = str(resume_ckpt) if resume_ckpt is not None and resume_ckpt.is_file() else None  # else from epoch 0
        trainer.fit(model, datamodule=datamodule, ckpt_path=start)
    finally:
        sigterm.deferred = False
    # This process's share plus what the interrupted ones spent; after a spawned fit, the first worker's count.
    fit_seconds = float(trainer.callback_metrics.get(FIT_SECONDS, fit_timer.seconds))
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
    metrics[FIT_SECONDS] = fit_seconds

    best = trainer.checkpoint_callback.best_model_path if trainer.checkpoint_callback else ""
    if cfg.get("test") and not trainer.fast_dev_run:
        results = trainer.test(model, datamodule=datamodule, ckpt_path=best or None, verbose=False)
        for r in results:
            metrics.update({k: float(v) for k, v in r.items()})
    if trainer.checkpoint_callback:
        # Named after what the checkpoint callback monitored: val/action_acc, or rollout/success_rate.
        monitored = trainer.checkpoint_callback.monitor or "none"
        metrics[f"best/{monitored.replace('/', '_')}"] = float(trainer.checkpoint_callback.best_model_score or 0.0)

    sigterm.check()  # not FINISHED after a SIGTERM, even one whose raise the test phase lost
    if monitor is not None:
        monitor.finish()  # its last samples land before the run is closed
    if logger is not None:
        finish_training_run(
            logger.experiment,
            logger.run_id,
            fit_seconds,
            datamodule,
            best,
            Path(trainer.default_root_dir),
            lambda path: kind.log_model(cfg, logger.run_id, path, metrics),
            figures=kind.figures,
            model_tag=kind.model_tag,
            model_name=kind.model_name,
        )
        metrics["run_id"] = logger.run_id
    log.info("metrics: %s", {k: v for k, v in metrics.items() if k.split("/")[0] in set(datamodule.splits) - {"train"}})
    return metrics
