"""The kinds of model the one training run (`src.training.run`) trains: the planner (``train.py``, `PLANNER`) and
the learned board encoder of the camera observer (``train_perception.py``, `BOARD_ENCODER`).

Seeding, resume, the run directory's lock, MLflow, fit, test and a finished run's contents are the run's own; a
model kind gives the start-up checks, the builder and the model logged at the end. Light to import: each part
loads what it needs when called, so that an entry point's config check runs before Lightning loads.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig


@dataclass(frozen=True)
class ModelKind:
    check: Callable[[DictConfig], None]  # raises ConfigError for the first bad key
    build: Callable[[DictConfig], tuple]  # (datamodule, LightningModule), not set up
    log_model: Callable[[DictConfig, str, Path, dict], None]  # (cfg, run id, best checkpoint, metrics)
    # Raises CheckpointError for a file this kind's run cannot continue from (resume, ckpt_path, a requeue).
    check_checkpoint: Callable[[Path], None]
    figures: bool = True  # the paper's figures (the planner's curves)
    model_tag: str = "planner_model"  # the run's tag that holds the logged model's URI
    model_name: str = "planner"  # the logged model's name in the run


def _check_planner(cfg: DictConfig) -> None:
    from src.training.checks import check_train_config

    check_train_config(cfg)


def _build_planner(cfg: DictConfig) -> tuple:
    from src.training.builder import build

    _, datamodule, module = build(cfg)
    return datamodule, module


def _check_planner_checkpoint(path: Path) -> None:
    from src.policies.checkpoint import load_checkpoint

    load_checkpoint(path)


def _log_planner(cfg: DictConfig, run_id: str, best: Path, metrics: dict) -> None:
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
        from src.task.spec import as_spec

        info = log_planner_model(
            best,
            REPO_ROOT / "src",
            registered_model_name=name,
            max_steps=int(cfg.data.long_max_len),
            task=as_spec(cfg.get("task")),
        )
        if name and info.registered_model_version is not None:
            for key, value in metrics.items():
                if key.startswith(("val/", "rollout/", "test/", "long/")):
                    client.set_model_version_tag(name, str(info.registered_model_version), key, f"{value:.6g}")
        client.set_tag(run_id, "planner_model", info.model_uri)


def _check_board_encoder(cfg: DictConfig) -> None:
    from src.training.checks import check_perception_config

    check_perception_config(cfg)


def _build_board_encoder(cfg: DictConfig) -> tuple:
    from src.training.builder import build_board_encoder

    return build_board_encoder(cfg)


def _check_board_encoder_checkpoint(path: Path) -> None:
    from src.envs.arm.learned import load_encoder
    from src.envs.base import EnvConfigError
    from src.policies.checkpoint_path import CheckpointError

    try:
        load_encoder(path)
    except EnvConfigError as exc:
        cause = exc.__cause__
        raise CheckpointError(
            f"checkpoint {str(path)!r} is not a train_perception.py checkpoint ({type(cause).__name__}: {cause})"
        ) from exc


def _log_board_encoder(cfg: DictConfig, run_id: str, best: Path, metrics: dict) -> None:
    """The encoder's network as the run's PyTorch model (frames in, logits out); with
    ``logger.register_model=<name>``, a new version of that registered model."""
    import mlflow
    import numpy as np
    import torch

    from src import REPO_ROOT
    from src.envs.arm.learned import load_encoder

    net = load_encoder(best)
    example = np.zeros((2, net.size, net.size, 3), np.uint8)  # two frames: the export keeps the batch size free
    name = cfg.logger.get("register_model")
    mlflow.set_tracking_uri(cfg.logger.tracking_uri)
    mlflow.set_registry_uri(cfg.logger.tracking_uri)
    client = mlflow.MlflowClient(cfg.logger.tracking_uri, registry_uri=cfg.logger.tracking_uri)
    with mlflow.start_run(run_id=run_id):  # see _log_planner: MLflow 3 links a logged model to the fluent run
        with torch.no_grad():
            signature = mlflow.models.infer_signature(example, net(torch.from_numpy(example)).numpy())
        info = mlflow.pytorch.log_model(
            net,
            name="board_encoder",
            signature=signature,
            input_example=example,
            code_paths=[str(REPO_ROOT / "src")],
            registered_model_name=name,
            # Named, not inferred: the inference loads the model in a subprocess, seconds a run (docs/perception.md).
            pip_requirements=encoder_requirements(),
        )
        client.set_tag(run_id, "encoder_model", info.model_uri)


def encoder_requirements() -> list[str]:
    """The logged encoder's pip requirements, pinned to this environment: MLflow's defaults for a PyTorch model
    (torch, cloudpickle), lightning (`src.models.board_encoder`, the pickled class's module, imports it) and numpy
    (the frames' type)."""
    from importlib.metadata import version

    import mlflow.pytorch

    return [*mlflow.pytorch.get_default_pip_requirements(), f"lightning=={version('lightning')}",
            f"numpy=={version('numpy')}"]  # fmt: skip


PLANNER = ModelKind(_check_planner, _build_planner, _log_planner, _check_planner_checkpoint)
BOARD_ENCODER = ModelKind(
    _check_board_encoder,
    _build_board_encoder,
    _log_board_encoder,
    _check_board_encoder_checkpoint,
    figures=False,
    model_tag="encoder_model",
    model_name="board_encoder",
)
