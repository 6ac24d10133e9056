"""Train the planner: ``python train.py [overrides]``; ``-m`` for sweeps. See README.md."""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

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
    from src.training.entry import train as train_recipe
    from src.training.recipes import PLANNER

    return train_recipe(cfg, PLANNER)


@hydra.main(version_base="1.3", config_path="conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    from src.training.entry import run_job
    from src.training.recipes import PLANNER

    metrics = run_job(cfg, PLANNER)
    # The value an optimising sweeper (hparams_search=optuna) maximises.
    objective = cfg.get("optimized_metric")
    return metrics.get(objective) if objective else None


def validate_sweep_jobs(argv: list[str]) -> None:
    """Every job of a sweep, checked before the first starts (a bad value is reported, nothing runs)."""
    from src.training.recipes import PLANNER

    validate_sweep(argv, CONF_DIR, "train", PLANNER.validate)


if __name__ == "__main__":
    exit_on_config_error(check_group_overrides, sys.argv[1:], CONF_DIR)
    if is_multirun(sys.argv[1:]):
        exit_on_config_error(validate_sweep_jobs, sys.argv[1:])
    main()
