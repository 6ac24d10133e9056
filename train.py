"""Train the planner: ``python train.py [overrides]``; ``-m`` for sweeps. See README.md."""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, open_dict

from src.config.checks import check_group_overrides
from src.config.errors import exit_on_config_error
from src.config.resolvers import register_resolvers
from src.config.sweeps import is_multirun, validate_sweep

CONF_DIR = Path(__file__).resolve().parent / "conf"
# Before @hydra.main composes the config; at module level, so sweep workers that import this file get it too.
register_resolvers()


def train(cfg: DictConfig) -> dict[str, float]:
    """Generate/load data, train, test the best checkpoint; return the final metrics.

    Raises `ConfigError` before anything is generated or tracked if a value is invalid.
    """
    from src.training.resume import requeued_checkpoint, resume_target
    from src.training.validation import validate_train_config

    # Before Lightning loads (seconds): a bad value, or a ckpt_path / resume=true that cannot be continued, fails
    # at once. run_training repeats both (read-only) checks.
    validate_train_config(cfg)
    requeued = requeued_checkpoint(cfg)
    if requeued is not None:  # SLURM runs this job again: it goes on from its own last checkpoint
        with open_dict(cfg):
            cfg.ckpt_path = str(requeued)
    resume_target(cfg)
    from src.tracking.store import bound_http_retries, server_unavailable
    from src.training.run import run_training

    tracking_uri = cfg.logger.tracking_uri if cfg.get("logger") else None
    bound_http_retries(tracking_uri)
    try:
        return run_training(cfg)
    except Exception as exc:
        gone = server_unavailable(exc, tracking_uri)
        if gone is None:
            raise
        raise gone from exc


@hydra.main(version_base="1.3", config_path="conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    from src.tracking.store import TrackingServerUnavailable

    try:
        metrics = exit_on_config_error(train, cfg)
    except TrackingServerUnavailable as err:  # not the user's mistake (exit 1), and nothing to add to the line
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    # The value an optimising sweeper (hparams_search=optuna) maximises.
    objective = cfg.get("optimized_metric")
    return metrics.get(objective) if objective else None


def validate_sweep_jobs(argv: list[str]) -> None:
    """Every job of a sweep, checked before the first starts (a bad value is reported, nothing runs)."""
    from src.training.validation import validate_train_config

    validate_sweep(argv, CONF_DIR, "train", validate_train_config)


if __name__ == "__main__":
    exit_on_config_error(check_group_overrides, sys.argv[1:], CONF_DIR)
    if is_multirun(sys.argv[1:]):
        exit_on_config_error(validate_sweep_jobs, sys.argv[1:])
    main()
