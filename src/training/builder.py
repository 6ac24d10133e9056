"""The one builder of a training run's parts from its config: encoder, datamodule and LightningModule (the
planner's, `build`), or datamodule and LightningModule (the learned board encoder's, `build_board_encoder`).

`train.py`, `bench/` and the tests all build through `build`, so that what is measured and tested is what trains.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig, OmegaConf

from src.data.datamodule import ExpertDataModule
from src.data.encoding import CubesEncoder, Encoder, SetEncoder
from src.data.frames import TEST_SPLITS, FrameDataModule
from src.models.board_encoder import BoardEncoderModule
from src.models.lit_module import TeacherForcingModule
from src.task.spec import as_spec
from src.task.world import num_actions


def net_inputs(encoder: Encoder) -> dict:
    """What a network takes from its encoder: the set network its token and global sizes; a flat one its input
    size and, for a permute task, an action per cube slot (the swap's network keeps its config as it was)."""
    if isinstance(encoder, SetEncoder):
        return {"token_size": encoder.token_size, "global_size": encoder.global_size}
    if isinstance(encoder, CubesEncoder):
        return {"input_size": encoder.input_size, "num_actions": num_actions(encoder.slots)}
    return {"input_size": encoder.input_size}


def build(cfg: DictConfig) -> tuple[Encoder, ExpertDataModule, TeacherForcingModule]:
    """(encoder, datamodule, module) of a composed training config. The datamodule is not set up (no data is
    generated or read yet); the network's weights are drawn from torch's global generator, as seeded by the caller.
    """
    task = as_spec(cfg.get("task"))
    # The task as its settings: Hydra would try to turn a TaskSpec into a structured config.
    encoder = hydra.utils.instantiate(cfg.encoding, task=task.settings())
    datamodule = hydra.utils.instantiate(cfg.data, encoder=encoder, task=task.settings())
    net_config = OmegaConf.to_container(cfg.model.net, resolve=True)
    net_config.update(grid_size=cfg.data.grid_size, **net_inputs(encoder))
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
        **({"task_config": task.settings()} if not task.is_swap else {}),
        _convert_="all",
    )
    return encoder, datamodule, module


def build_board_encoder(cfg: DictConfig) -> tuple[FrameDataModule, BoardEncoderModule]:
    """(datamodule, module) of a composed ``train_perception`` config (the learned detector's encoder); the
    datamodule is not set up (no frame is rendered or read yet)."""
    datamodule = hydra.utils.instantiate(cfg.data)
    settings = datamodule.source.settings()
    net_config = OmegaConf.to_container(cfg.model.net, resolve=True)
    net_config.update({key: settings[key] for key in ("grid_size", "cubes", "cell_px", "margin")})
    net = hydra.utils.instantiate(net_config)
    net_config["target"] = net_config.pop("_target_")
    module = hydra.utils.instantiate(
        cfg.model, net=net, net_config=net_config, test_splits=list(TEST_SPLITS), _convert_="all"
    )
    return datamodule, module
