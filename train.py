"""Train the planner: ``python train.py [overrides]``; ``-m`` for sweeps. See README.md."""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from src.config.checks import check_group_overrides
from src.config.commands import run_hydra_main
from src.config.errors import exit_on_config_error
from src.config.resolvers import register_resolvers
from src.config.sweeps import check_sweep, is_multirun

CONF_DIR = Path(__file__).resolve().parent / "conf"
# Before @hydra.main composes the config; at module level, so sweep workers that import this file get it too.
register_resolvers()


@hydra.main(version_base="1.3", config_path="conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    from src.training.model_kinds import PLANNER
    from src.training.run import train_command

    return train_command(cfg, PLANNER)


if __name__ == "__main__":
    exit_on_config_error(check_group_overrides, sys.argv[1:], CONF_DIR)
    if is_multirun(sys.argv[1:]):  # every job of a sweep, checked before the first starts
        from src.training.model_kinds import PLANNER

        exit_on_config_error(check_sweep, sys.argv[1:], CONF_DIR, "train", PLANNER.check)
    run_hydra_main(main, sys.argv[1:], CONF_DIR, "train")
