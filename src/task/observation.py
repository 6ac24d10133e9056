"""The planner's observation: a dict of integer cells and the gripper bit, and its validation.

    {"cube_a": (x, y), "cube_b": (x, y), "gripper_full": bool, "temp": (x, y)}

A held cube reports the cell it last rested on, in every env. `validate_observation` turns the dict into
the 7 integers of `world.OBS_FIELDS`, or raises a one-line ValueError naming the field.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from src.task.world import NONE, WorldState

OBS_KEYS = ("cube_a", "cube_b", "gripper_full", "temp")
CELL_KEYS = ("cube_a", "cube_b", "temp")


def validate_observation(obs: Any, grid_size: int) -> tuple[int, ...]:
    """The observation as the 7 integers of `world.OBS_FIELDS`, or a ValueError naming the field."""
    if not isinstance(obs, dict):
        raise ValueError(f"observation must be a dict with keys {list(OBS_KEYS)}, got {type(obs).__name__}")
    missing = [k for k in OBS_KEYS if k not in obs]
    if missing:
        raise ValueError(f"observation is missing {missing}; required keys are {list(OBS_KEYS)}")
    extra = sorted(set(obs) - set(OBS_KEYS))
    if extra:
        raise ValueError(f"observation has unknown keys {extra}; allowed keys are {list(OBS_KEYS)}")
    cells = {}
    for key in CELL_KEYS:
        value = obs[key]
        if (
            not isinstance(value, tuple | list | np.ndarray)
            or len(value) != 2
            or not all(isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_) for v in value)
        ):
            raise ValueError(f"observation[{key!r}] must be a pair of ints (x, y), got {value!r}")
        x, y = int(value[0]), int(value[1])
        if not (0 <= x < grid_size and 0 <= y < grid_size):
            raise ValueError(f"observation[{key!r}]={value!r} is off the grid; x and y must be in [0, {grid_size - 1}]")
        cells[key] = (x, y)
    grip = obs["gripper_full"]
    if not isinstance(grip, bool | np.bool_):
        raise ValueError(f"observation['gripper_full'] must be a bool, got {grip!r}")
    if cells["cube_a"] == cells["cube_b"]:
        raise ValueError(f"observation puts cube_a and cube_b on one cell {cells['cube_a']}; they must differ")
    return (*cells["cube_a"], *cells["cube_b"], int(bool(grip)), *cells["temp"])


def observation_dict(state: WorldState) -> dict:
    """The planner observation of a world state (a held cube reports its last resting cell)."""
    return {"cube_a": state.a, "cube_b": state.b, "gripper_full": state.held != NONE, "temp": state.temp}
