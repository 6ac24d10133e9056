"""Observation encoders: integer observations [..., 7] -> network inputs [..., input_size].

Both the datamodule and the online planner encode through these classes, so a checkpoint's
encoder is rebuilt exactly from its stored config.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from src.task.world import OBS_DIM

COORD_COLUMNS = (0, 1, 2, 3, 5, 6)  # ax, ay, bx, by, tx, ty
GRIPPER_COLUMN = 4


class Encoder:
    """Base class; ``name`` is what the ``encoding=`` config group and checkpoints call it."""

    name: str = ""

    def __init__(self, grid_size: int):
        self.grid_size = int(grid_size)

    @property
    def input_size(self) -> int:
        raise NotImplementedError

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """obs: [..., 7] integer tensor -> [..., input_size] float32."""
        raise NotImplementedError

    def decode(self, x: torch.Tensor) -> torch.Tensor:
        """Inverse of `encode`: [..., input_size] -> [..., 7] int64."""
        raise NotImplementedError

    def encode_one(self, obs: tuple[int, ...]) -> np.ndarray:
        """One observation (7 ints) -> [input_size] float32, without torch (the planner's hot path)."""
        return self.encode(torch.tensor(obs).view(1, -1))[0].numpy()

    def config(self) -> dict:
        return {"name": self.name, "grid_size": self.grid_size}


class DiscreteEncoder(Encoder):
    """The paper's encoding: one-hot of ``grid_size`` inputs per coordinate, plus the gripper bit.

    Layout: ax, ay, bx, by one-hots, gripper, tx, ty one-hots (6 * grid_size + 1 inputs).
    """

    name = "discrete"

    @property
    def input_size(self) -> int:
        return 6 * self.grid_size + 1

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        obs = obs.long()
        hot = F.one_hot(obs[..., list(COORD_COLUMNS)], self.grid_size).float()  # [..., 6, G]
        hot = hot.flatten(-2)
        g = self.grid_size
        grip = obs[..., GRIPPER_COLUMN : GRIPPER_COLUMN + 1].float()
        return torch.cat([hot[..., : 4 * g], grip, hot[..., 4 * g :]], dim=-1)

    def encode_one(self, obs: tuple[int, ...]) -> np.ndarray:
        g = self.grid_size
        x = np.zeros(self.input_size, dtype=np.float32)
        ax, ay, bx, by, grip, tx, ty = obs
        x[[ax, g + ay, 2 * g + bx, 3 * g + by, 4 * g + 1 + tx, 5 * g + 1 + ty]] = 1.0
        x[4 * g] = grip
        return x

    def decode(self, x: torch.Tensor) -> torch.Tensor:
        g = self.grid_size
        coords = torch.cat([x[..., : 4 * g], x[..., 4 * g + 1 :]], dim=-1)
        coords = coords.unflatten(-1, (6, g)).argmax(-1)
        grip = x[..., 4 * g].round().long()
        out = torch.empty((*x.shape[:-1], OBS_DIM), dtype=torch.long)
        out[..., list(COORD_COLUMNS)] = coords
        out[..., GRIPPER_COLUMN] = grip
        return out


class ContinuousEncoder(Encoder):
    """Each coordinate scaled to [0, 1] (cell / (grid_size - 1)), plus the gripper bit: 7 inputs."""

    name = "continuous"

    @property
    def input_size(self) -> int:
        return OBS_DIM

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.float()
        scale = torch.full((OBS_DIM,), 1.0 / (self.grid_size - 1))
        scale[GRIPPER_COLUMN] = 1.0
        return x * scale

    def encode_one(self, obs: tuple[int, ...]) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32) / np.float32(self.grid_size - 1)
        x[GRIPPER_COLUMN] = obs[GRIPPER_COLUMN]
        return x

    def decode(self, x: torch.Tensor) -> torch.Tensor:
        scale = torch.full((OBS_DIM,), float(self.grid_size - 1))
        scale[GRIPPER_COLUMN] = 1.0
        return (x * scale).round().long()


ENCODERS = {cls.name: cls for cls in (DiscreteEncoder, ContinuousEncoder)}


def build_encoder(name: str, grid_size: int) -> Encoder:
    """The encoder called ``name``; a one-line ValueError lists the known ones otherwise."""
    if name not in ENCODERS:
        raise ValueError(f"encoding must be one of {sorted(ENCODERS)}, got {name!r}")
    return ENCODERS[name](grid_size)
