"""Observation encoders: integer observations [..., F] (a task's `ObsLayout`) -> network inputs [..., input_size].

Both the datamodule and the online planner encode through these classes, so a checkpoint's
encoder is rebuilt exactly from its stored config.

The swap's (7 integers): ``discrete`` (the paper's one-hot) and ``continuous`` (scaled to [0, 1]). With
``failure_signal`` an encoder reads an 8th column, the executor's report of the last action (a code into
`src.task.observation.REPORTS`), and appends it one-hot; without, any 8th column is ignored. With ``start_cells`` it
reads the episode's start cells of A and B (their goals, swapped) from 4 columns at the end, appended by the
datamodule (`with_start_cells`) and the planners from the first observation after a reset, and encodes them as it
encodes the observation's cells: the network no longer has to remember them over the episode.

A permute task's (`ObsLayout` with K cube slots and T TEMP cells, the report last when ``failure_signal``):
``slots``, the paper's layout widened to K slots (each slot's cell and goal one-hot and a present bit, the held
cube one-hot, the TEMP cells one-hot, the report), for a network of a fixed K; and ``set``, one token per cube
(its cell and goal one-hot, with ``goal_bits`` whether it is home and whether its goal is taken, a held bit, a
present bit) followed by the TEMP cells and the report, for a network that reads any number of tokens
(`src.models.networks.SetRecurrentNet`).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from src.task.observation import REPORTS, report_codes
from src.task.spec import ObsLayout, as_spec
from src.task.world import OBS_DIM

COORD_COLUMNS = (0, 1, 2, 3, 5, 6)  # ax, ay, bx, by, tx, ty
GRIPPER_COLUMN = 4


class Encoder:
    """Base class; ``name`` is what the ``encoding=`` config group and checkpoints call it."""

    name: str = ""
    # The task family whose observations it reads: the swap's 7 values, or a permute task's layout.
    reads_swap: bool = True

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


def _one_hot_cells(values: torch.Tensor, grid_size: int) -> torch.Tensor:
    """[..., n] coordinates, -1 for none -> [..., n * grid_size] one-hots (all zeros for -1)."""
    v = values.long()
    return (F.one_hot(v.clamp(min=0), grid_size) * (v >= 0).unsqueeze(-1)).float().flatten(-2)


def _one_hot_cells_np(values, grid_size: int) -> np.ndarray:
    x = np.zeros(len(values) * grid_size, dtype=np.float32)
    idx = [i * grid_size + int(v) for i, v in enumerate(values) if v >= 0]
    x[idx] = 1.0
    return x


class CubesEncoder(Encoder):
    """Base of the permute tasks' encoders: a `TaskSpec`'s `ObsLayout` in, ``slots`` cube slots (the most cubes
    a training episode has) and ``n_temps`` TEMP cells."""

    reads_swap = False

    def __init__(self, grid_size: int, slots: int, n_temps: int = 1, failure_signal: bool = False):
        super().__init__(grid_size, failure_signal, start_cells=False)
        self.slots, self.n_temps = int(slots), int(n_temps)

    def layout(self, width: int | None = None) -> ObsLayout:
        """The layout of rows ``width`` columns wide (the report excluded), or of this encoder's slots."""
        if width is None:
            return ObsLayout(self.slots, self.n_temps)
        return ObsLayout.of_width(width, self.n_temps)

    def _split(self, obs: torch.Tensor) -> tuple[ObsLayout, torch.Tensor, torch.Tensor | None]:
        report = obs[..., -1] if self.failure_signal else None
        base = obs[..., :-1] if self.failure_signal else obs
        return self.layout(base.shape[-1]), base.long(), report

    def _report(self, report: torch.Tensor | None, like: torch.Tensor) -> list[torch.Tensor]:
        return [] if report is None else [F.one_hot(report.long(), len(REPORTS)).to(like.dtype)]

    def encode_one(self, obs: tuple[int, ...]) -> np.ndarray:
        """One row, in NumPy (the planner's hot path): `encode`'s values."""
        raise NotImplementedError

    def _one(self, obs: tuple[int, ...]):
        """(layout, the row's base values, the report's one-hot or none)."""
        base = obs[:-1] if self.failure_signal else obs
        report = np.zeros(len(REPORTS) if self.failure_signal else 0, dtype=np.float32)
        if self.failure_signal:
            report[obs[-1]] = 1.0
        return self.layout(len(base)), base, report

    def config(self) -> dict:
        extra = {"failure_signal": True} if self.failure_signal else {}
        return {"name": self.name, "grid_size": self.grid_size, "slots": self.slots, "n_temps": self.n_temps, **extra}


class SlotsEncoder(CubesEncoder):
    """The paper's one-hot layout widened to ``slots`` cubes: per slot its cell and goal one-hot and a present bit,
    then the held cube one-hot, the TEMP cells one-hot and the report. Its size fixes the cube count."""

    name = "slots"

    @property
    def input_size(self) -> int:
        g, k = self.grid_size, self.slots
        return k * (4 * g + 1) + k + 2 * g * self.n_temps + (len(REPORTS) if self.failure_signal else 0)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        layout, base, report = self._split(obs)
        if layout.slots != self.slots:
            raise ValueError(f"observations of {layout.slots} cube slots; this encoder reads {self.slots}")
        g, k = self.grid_size, self.slots
        cubes = base[..., : 2 * k].unflatten(-1, (k, 2))
        goals = base[..., layout.goal_column(0) :].unflatten(-1, (k, 2))
        per_slot = torch.cat(
            [_one_hot_cells(cubes, g), _one_hot_cells(goals, g),
             (cubes[..., :1] >= 0).float()],
            dim=-1,
        ).flatten(-2)  # fmt: skip
        held = base[..., layout.held_column]
        held_hot = (F.one_hot(held.clamp(min=0), k) * (held >= 0).unsqueeze(-1)).float()
        temps = _one_hot_cells(base[..., layout.temp_column(0) : layout.goal_column(0)], g)
        return torch.cat([per_slot, held_hot, temps, *self._report(report, per_slot)], dim=-1)

    def encode_one(self, obs: tuple[int, ...]) -> np.ndarray:
        layout, base, report = self._one(obs)
        g, k = self.grid_size, self.slots
        slots = np.zeros((k, 4 * g + 1), dtype=np.float32)
        goals = layout.goal_column(0)
        for i in range(k):
            if base[2 * i] >= 0:
                slots[
                    i, [base[2 * i], g + base[2 * i + 1], 2 * g + base[goals + 2 * i], 3 * g + base[goals + 2 * i + 1]]
                ] = 1
                slots[i, -1] = 1
        held = np.zeros(k, dtype=np.float32)
        if base[layout.held_column] >= 0:
            held[base[layout.held_column]] = 1
        temps = _one_hot_cells_np(base[layout.temp_column(0) : goals], g)
        return np.concatenate([slots.ravel(), held, temps, report])


class SetEncoder(CubesEncoder):
    """One token per cube slot, [cell one-hot (2 grid_size), goal one-hot (2 grid_size), held, present], then the
    TEMP cells one-hot and the report: `token_size` x K + `global_size`, for any K (`SetRecurrentNet` reads the
    count from the width).

    With ``goal_bits`` each token also says, before its held bit, whether the cube rests on its goal (``home``) and
    whether another cube rests there (``goal_taken``): what the expert's rules read, given rather than left for the
    network to find by comparing cells. An End is then "no cube away from home" however the cubes' cycles go."""

    name = "set"

    def __init__(
        self, grid_size: int, slots: int, n_temps: int = 1, failure_signal: bool = False, goal_bits: bool = False
    ):
        super().__init__(grid_size, slots, n_temps, failure_signal)
        self.goal_bits = bool(goal_bits)

    @property
    def token_size(self) -> int:
        return 4 * self.grid_size + 2 + (2 if self.goal_bits else 0)

    @property
    def global_size(self) -> int:
        return 2 * self.grid_size * self.n_temps + len(REPORTS)

    @property
    def input_size(self) -> int:
        """For this encoder's slots; a network built on it reads other counts too."""
        return self.slots * self.token_size + self.global_size

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        layout, base, report = self._split(obs)
        g, k = self.grid_size, layout.slots
        cubes = base[..., : 2 * k].unflatten(-1, (k, 2))
        goals = base[..., layout.goal_column(0) :].unflatten(-1, (k, 2))
        slot = torch.arange(k, device=base.device)
        held = (base[..., layout.held_column : layout.held_column + 1] == slot).float()
        present = (cubes[..., 0] >= 0).float()
        bits = [_goal_bits(cubes, goals, present > 0, held > 0)] if self.goal_bits else []
        tokens = torch.cat(
            [_one_hot_cells(cubes, g), _one_hot_cells(goals, g), *bits,
             held.unsqueeze(-1), present.unsqueeze(-1)],
            dim=-1,
        ).flatten(-2)  # fmt: skip
        temps = _one_hot_cells(base[..., layout.temp_column(0) : layout.goal_column(0)], g)
        reports = self._report(report, tokens) or [torch.zeros((*temps.shape[:-1], len(REPORTS)), device=base.device)]
        return torch.cat([tokens, temps, *reports], dim=-1)

    def encode_one(self, obs: tuple[int, ...]) -> np.ndarray:
        layout, base, report = self._one(obs)
        g, k = self.grid_size, layout.slots
        tokens = np.zeros((k, self.token_size), dtype=np.float32)
        goals, held = layout.goal_column(0), base[layout.held_column]
        present = [i for i in range(k) if base[2 * i] >= 0]
        cols = [
            c
            for i in present
            for c in (base[2 * i], g + base[2 * i + 1], 2 * g + base[goals + 2 * i], 3 * g + base[goals + 2 * i + 1])
        ]
        tokens[[i for i in present for _ in range(4)], cols] = 1  # one fancy index for every cube's four one-hots
        tokens[present, -1] = 1
        if held >= 0:
            tokens[held, -2] = 1
        if self.goal_bits:
            at = {(base[2 * i], base[2 * i + 1]): i for i in range(k) if base[2 * i] >= 0 and i != held}  # resting
            for i in range(k):
                if base[2 * i] >= 0:
                    on_goal = at.get((base[goals + 2 * i], base[goals + 2 * i + 1]))
                    tokens[i, -4] = on_goal == i
                    tokens[i, -3] = on_goal is not None and on_goal != i
        temps = _one_hot_cells_np(base[layout.temp_column(0) : goals], g)
        return np.concatenate([tokens.ravel(), temps, report if len(report) else np.zeros(len(REPORTS), np.float32)])

    def config(self) -> dict:
        # goal_bits only when set: the checkpoints and cache keys from before it stay as they were.
        return {**super().config(), **({"goal_bits": True} if self.goal_bits else {})}


def _goal_bits(cubes: torch.Tensor, goals: torch.Tensor, present: torch.Tensor, held: torch.Tensor) -> torch.Tensor:
    """Per cube [..., K, 2]: whether it rests on its goal, and whether another resting cube does (a held cube rests
    nowhere; its cell is the one it last rested on)."""
    resting = present & ~held
    on = (cubes.unsqueeze(-2) == goals.unsqueeze(-3)).all(-1) & resting.unsqueeze(-1)  # [..., j on i's goal, i]
    mine = torch.eye(cubes.shape[-2], dtype=torch.bool, device=cubes.device)
    home = (on & mine).any(-2)
    taken = (on & ~mine).any(-2) & present
    return torch.stack([home, taken], dim=-1).float()


ENCODERS = {cls.name: cls for cls in (DiscreteEncoder, ContinuousEncoder, SlotsEncoder, SetEncoder)}


def build_encoder(
    name: str, grid_size: int, failure_signal: bool = False, start_cells: bool = False, task=None, goal_bits=False
) -> Encoder:
    """The encoder called ``name`` for ``task`` (a `TaskSpec` or its config; None: the swap); a one-line ValueError
    lists the known ones, or names the task the encoder cannot read, otherwise."""
    if name not in ENCODERS:
        raise ValueError(f"encoding must be one of {sorted(ENCODERS)}, got {name!r}")
    if not isinstance(goal_bits, bool):
        raise ValueError(f"encoding.goal_bits must be true or false, got {goal_bits!r}")
    if goal_bits and name != "set":
        raise ValueError(f"encoding.goal_bits=true is encoding=set's; encoding={name} has no cube tokens")
    spec = as_spec(task)
    cls = ENCODERS[name]
    readers = sorted(n for n, c in ENCODERS.items() if c.reads_swap == spec.is_swap)
    if cls.reads_swap != spec.is_swap:
        raise ValueError(f"encoding={name} does not read task={spec.name}'s observations; use one of {readers}")
    if spec.is_swap:
        return cls(grid_size, failure_signal, start_cells)
    if start_cells:
        raise ValueError(f"encoding.start_cells=true is the swap's; task={spec.name} gives each cube's goal")
    return cls(grid_size, spec.n_max, spec.n_temps, failure_signal, **_goal_bits_kwarg(goal_bits))


def _goal_bits_kwarg(goal_bits: bool) -> dict:
    """``goal_bits`` for `SetEncoder` when set; the slots encoder takes none."""
    return {"goal_bits": True} if goal_bits else {}


def encoder_from_config(config: dict) -> Encoder:
    """The encoder an `Encoder.config()` dict (as a checkpoint stores it) describes."""
    cls = ENCODERS[config["name"]]
    if not cls.reads_swap:
        return cls(
            config["grid_size"], config["slots"], config.get("n_temps", 1), config.get("failure_signal", False),
            **_goal_bits_kwarg(config.get("goal_bits", False)),
        )  # fmt: skip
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
