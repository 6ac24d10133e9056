"""Observation encoders: integer observations [..., 7] -> network inputs [..., input_size].

Both the datamodule and the online planner encode through these classes, so a checkpoint's
encoder is rebuilt exactly from its stored config. With ``failure_signal`` an encoder reads an 8th
column, the executor's report of the last action (a code into `src.task.observation.REPORTS`), and
appends it one-hot; without, any 8th column is ignored. With ``start_cells`` it reads the episode's start
cells of A and B (their goals, swapped) from 4 columns at the end, appended by the datamodule
(`with_start_cells`) and the planners from the first observation after a reset, and encodes them as it
encodes the observation's cells: the network no longer has to remember them over the episode.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from src.task.observation import REPORTS, report_codes
from src.task.world import OBS_DIM

COORD_COLUMNS = (0, 1, 2, 3, 5, 6)  # ax, ay, bx, by, tx, ty
GRIPPER_COLUMN = 4


class Encoder:
    """Base class; ``name`` is what the ``encoding=`` config group and checkpoints call it."""

    name: str = ""

    def __init__(self, grid_size: int, failure_signal: bool = False, start_cells: bool = False):
        self.grid_size = int(grid_size)
        self.failure_signal = bool(failure_signal)
        self.start_cells = bool(start_cells)

    @property
    def input_size(self) -> int:
        reports = len(REPORTS) if self.failure_signal else 0
        return self.base_size + reports + (self.cells_size(4) if self.start_cells else 0)

    @property
    def base_size(self) -> int:
        """Inputs for the 7 observation integers."""
        raise NotImplementedError

    def cells_size(self, n: int) -> int:
        """Inputs for ``n`` coordinates encoded as the observation's are."""
        raise NotImplementedError

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """obs: [..., 7] integer tensor ([..., 8] with ``failure_signal``; with ``start_cells``, the episode's
        start cells of A and B as 4 more columns at the end, `with_start_cells`) -> [..., input_size] float32."""
        parts = [self.encode_base(obs[..., :OBS_DIM])]
        if self.failure_signal:
            parts.append(F.one_hot(obs[..., OBS_DIM].long(), len(REPORTS)).to(parts[0].dtype))
        if self.start_cells:
            parts.append(self.encode_cells(obs[..., -4:]))
        return torch.cat(parts, dim=-1) if len(parts) > 1 else parts[0]

    def encode_base(self, obs: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def encode_cells(self, cells: torch.Tensor) -> torch.Tensor:
        """[..., n] coordinates -> [..., cells_size(n)], as `encode_base` encodes the observation's."""
        raise NotImplementedError

    def decode(self, x: torch.Tensor) -> torch.Tensor:
        """Inverse of `encode`: [..., input_size] -> [..., 7] int64."""
        raise NotImplementedError

    def encode_one(self, obs: tuple[int, ...]) -> np.ndarray:
        """One observation (7 ints; 8 with ``failure_signal``; the start cells last with ``start_cells``) ->
        [input_size] float32, without torch (the planner's hot path)."""
        parts = [self.encode_one_base(obs[:OBS_DIM])]
        if self.failure_signal:
            report = np.zeros(len(REPORTS), dtype=np.float32)
            report[obs[OBS_DIM]] = 1.0
            parts.append(report)
        if self.start_cells:
            parts.append(self.encode_one_cells(obs[-4:]))
        return np.concatenate(parts) if len(parts) > 1 else parts[0]

    def encode_one_base(self, obs: tuple[int, ...]) -> np.ndarray:
        raise NotImplementedError

    def encode_one_cells(self, cells: tuple[int, ...]) -> np.ndarray:
        """`encode_cells` of one observation's coordinates, in NumPy."""
        raise NotImplementedError

    def config(self) -> dict:
        # failure_signal and start_cells only when set: checkpoints and cache keys from before them stay as they were.
        extra = {"failure_signal": True} if self.failure_signal else {}
        if self.start_cells:
            extra["start_cells"] = True
        return {"name": self.name, "grid_size": self.grid_size, **extra}


class DiscreteEncoder(Encoder):
    """The paper's encoding: one-hot of ``grid_size`` inputs per coordinate, plus the gripper bit.

    Layout: ax, ay, bx, by one-hots, gripper, tx, ty one-hots (6 * grid_size + 1 inputs).
    """

    name = "discrete"

    @property
    def base_size(self) -> int:
        return 6 * self.grid_size + 1

    def cells_size(self, n: int) -> int:
        return n * self.grid_size

    def encode_cells(self, cells: torch.Tensor) -> torch.Tensor:
        return F.one_hot(cells.long(), self.grid_size).float().flatten(-2)

    def encode_one_cells(self, cells: tuple[int, ...]) -> np.ndarray:
        x = np.zeros(len(cells) * self.grid_size, dtype=np.float32)
        x[[i * self.grid_size + int(c) for i, c in enumerate(cells)]] = 1.0
        return x

    def encode_base(self, obs: torch.Tensor) -> torch.Tensor:
        obs = obs.long()
        hot = F.one_hot(obs[..., list(COORD_COLUMNS)], self.grid_size).float()  # [..., 6, G]
        hot = hot.flatten(-2)
        g = self.grid_size
        grip = obs[..., GRIPPER_COLUMN : GRIPPER_COLUMN + 1].float()
        return torch.cat([hot[..., : 4 * g], grip, hot[..., 4 * g :]], dim=-1)

    def encode_one_base(self, obs: tuple[int, ...]) -> np.ndarray:
        g = self.grid_size
        x = np.zeros(self.base_size, dtype=np.float32)
        ax, ay, bx, by, grip, tx, ty = obs
        x[[ax, g + ay, 2 * g + bx, 3 * g + by, 4 * g + 1 + tx, 5 * g + 1 + ty]] = 1.0
        x[4 * g] = grip
        return x

    def decode(self, x: torch.Tensor) -> torch.Tensor:
        g = self.grid_size
        x = x[..., : self.base_size]  # the report, if any, is not part of the 7 integers
        coords = torch.cat([x[..., : 4 * g], x[..., 4 * g + 1 :]], dim=-1)
        coords = coords.unflatten(-1, (6, g)).argmax(-1)
        grip = x[..., 4 * g].round().long()
        out = torch.empty((*x.shape[:-1], OBS_DIM), dtype=torch.long, device=x.device)
        out[..., list(COORD_COLUMNS)] = coords
        out[..., GRIPPER_COLUMN] = grip
        return out


class ContinuousEncoder(Encoder):
    """Each coordinate scaled to [0, 1] (cell / (grid_size - 1)), plus the gripper bit: 7 inputs."""

    name = "continuous"

    @property
    def base_size(self) -> int:
        return OBS_DIM

    def cells_size(self, n: int) -> int:
        return n

    def encode_cells(self, cells: torch.Tensor) -> torch.Tensor:
        return cells.float() / (self.grid_size - 1)

    def encode_one_cells(self, cells: tuple[int, ...]) -> np.ndarray:
        return np.asarray(cells, dtype=np.float32) / np.float32(self.grid_size - 1)

    def encode_base(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.float()
        scale = torch.full((OBS_DIM,), 1.0 / (self.grid_size - 1), device=obs.device)
        scale[GRIPPER_COLUMN] = 1.0
        return x * scale

    def encode_one_base(self, obs: tuple[int, ...]) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32) / np.float32(self.grid_size - 1)
        x[GRIPPER_COLUMN] = obs[GRIPPER_COLUMN]
        return x

    def decode(self, x: torch.Tensor) -> torch.Tensor:
        x = x[..., : self.base_size]
        scale = torch.full((OBS_DIM,), float(self.grid_size - 1), device=x.device)
        scale[GRIPPER_COLUMN] = 1.0
        return (x * scale).round().long()


ENCODERS = {cls.name: cls for cls in (DiscreteEncoder, ContinuousEncoder)}


def build_encoder(name: str, grid_size: int, failure_signal: bool = False, start_cells: bool = False) -> Encoder:
    """The encoder called ``name``; a one-line ValueError lists the known ones otherwise."""
    if name not in ENCODERS:
        raise ValueError(f"encoding must be one of {sorted(ENCODERS)}, got {name!r}")
    return ENCODERS[name](grid_size, failure_signal, start_cells)


def encoder_from_config(config: dict) -> Encoder:
    """The encoder an `Encoder.config()` dict (as a checkpoint stores it) describes."""
    return build_encoder(
        config["name"], config["grid_size"], config.get("failure_signal", False), config.get("start_cells", False)
    )


def with_start_cells(obs: np.ndarray) -> np.ndarray:
    """Episodes' observation columns [N, T, F] with the episode's start cells of A and B (its first observation's
    ax, ay, bx, by) appended to every step: [N, T, F + 4], what an encoder with ``start_cells`` reads last."""
    start = np.broadcast_to(obs[:, :1, :4], obs.shape[:-1] + (4,))
    return np.concatenate([obs, start], axis=-1)


def with_reports(obs: np.ndarray, event: np.ndarray, action: np.ndarray) -> np.ndarray:
    """Episodes' observations [N, T, 7] with the executor's report of the previous step's action appended
    ([N, T, 8]; "ok" at the first step), from that step's event and action."""
    reports = np.zeros(obs.shape[:-1] + (1,), dtype=obs.dtype)
    reports[:, 1:, 0] = report_codes(event[:, :-1], action[:, :-1])
    return np.concatenate([obs, reports], axis=-1)
