"""The one builder of a training run's parts from its config: encoder, datamodule and LightningModule (the
planner's, `build`), or datamodule and LightningModule (the learned board encoder's, `build_board_encoder`).

`train.py`, `bench/` and the tests all build through `build`, so that what is measured and tested is what trains.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig, OmegaConf

from src.data.datamodule import SwapDataModule
from src.data.encoding import Encoder
from src.data.frames import TEST_SPLITS, FrameDataModule
from src.models.board_encoder import BoardEncoderModule
from src.models.lit_module import TeacherForcingModule


def build(cfg: DictConfig) -> tuple[Encoder, SwapDataModule, TeacherForcingModule]:
    """(encoder, datamodule, module) of a composed training config. The datamodule is not set up (no data is
    generated or read yet); the network's weights are drawn from torch's global generator, as seeded by the caller.
    """
    encoder = hydra.utils.instantiate(cfg.encoding)
    datamodule = hydra.utils.instantiate(cfg.data, encoder=encoder)
    net_config = OmegaConf.to_container(cfg.model.net, resolve=True)
    net_config.update(input_size=encoder.input_size, grid_size=cfg.data.grid_size)
    net = hydra.utils.instantiate(net_config)
    # Stored in the checkpoint without _target_, so that instantiate leaves it a plain dict.
    net_config["target"] = net_config.pop("_target_")
    # scheduler=none is an empty node: no scheduler, a constant learning rate.
    scheduler = hydra.utils.instantiate(cfg.scheduler) if cfg.get("scheduler") else None
    module = hydra.utils.instantiate(
        cfg.model,
        net=net,
        scheduler=scheduler,
        encoder_config=encoder.config(),
        net_config=net_config,
        failure_config=datamodule.failures.settings(),
        _convert_="all",
    )
    return encoder, datamodule, module


def build_board_encoder(cfg: DictConfig) -> tuple[FrameDataModule, BoardEncoderModule]:
    """(datamodule, module) of a composed ``train_perception`` config (the learned detector's encoder); the
    datamodule is not set up (no frame is rendered or read yet)."""
    datamodule = hydra.utils.instantiate(cfg.data)
    settings = datamodule.source.settings()
    net_config = OmegaConf.to_container(cfg.model.net, resolve=True)
    net_config.update(grid_size=settings["grid_size"], size=settings["size"])
    net = hydra.utils.instantiate(net_config)
    net_config["target"] = net_config.pop("_target_")
    module = hydra.utils.instantiate(
        cfg.model, net=net, net_config=net_config, test_splits=list(TEST_SPLITS), _convert_="all"
    )
    return datamodule, module
