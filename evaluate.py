"""Closed-loop evaluation of a trained planner: ``python evaluate.py checkpoint=... [env=robosuite] [overrides]``."""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from src.config.checks import check_group_overrides
from src.config.commands import run_hydra_main
from src.config.errors import exit_on_config_error
from src.config.resolvers import register_resolvers

CONF_DIR = Path(__file__).resolve().parent / "conf"
# Before @hydra.main composes the config; at module level, so sweep workers that import this file get it too.
register_resolvers()


@hydra.main(version_base="1.3", config_path="conf", config_name="eval")
def main(cfg: DictConfig) -> None:
    from src.evaluation.run import evaluate_command

    evaluate_command(cfg)


if __name__ == "__main__":
    exit_on_config_error(check_group_overrides, sys.argv[1:], CONF_DIR)
    run_hydra_main(main, sys.argv[1:], CONF_DIR, "eval")
