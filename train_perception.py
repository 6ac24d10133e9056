"""Train the camera observer's learned board encoder: ``python train_perception.py [overrides]``; then evaluate
with ``env.observer=camera env/perception=learned env.perception.checkpoint=<best.ckpt>``. docs/perception.md."""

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
register_resolvers()


@hydra.main(version_base="1.3", config_path="conf", config_name="train_perception")
def main(cfg: DictConfig) -> float | None:
    from src.training.model_kinds import BOARD_ENCODER
    from src.training.run import train_command

    return train_command(cfg, BOARD_ENCODER)


if __name__ == "__main__":
    exit_on_config_error(check_group_overrides, sys.argv[1:], CONF_DIR)
    run_hydra_main(main, sys.argv[1:], CONF_DIR, "train_perception")
