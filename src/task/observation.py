"""The planner's observation: a dict of integer cells and the gripper bit, and its validation.

    {"cube_a": (x, y), "cube_b": (x, y), "gripper_full": bool, "temp": (x, y), "last_report": "ok"}

A held cube reports the cell it last rested on, in every env. ``last_report`` is the executor's report of
the last action (one of `REPORT_LABELS`: ok, pick_slip, misplace; "ok" before the first); every env sends
it, and only a planner trained with ``encoding.failure_signal=true`` reads it (the paper's suggested
"other inputs like motion planner failures"). `validate_observation` turns the dict into the 7 integers of
`world.OBS_FIELDS` (and the report's code, when asked), or raises a one-line ValueError naming the field.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from src.task.events import Event
from src.task.world import NONE, PICK_A, PICK_B, WorldState

OBS_KEYS = ("cube_a", "cube_b", "gripper_full", "temp")
CELL_KEYS = ("cube_a", "cube_b", "temp")
REPORT_KEY = "last_report"
# What an executor can tell about its last action, by code: it did it, the pick came up empty, the cube
# landed elsewhere. Disturbances are not the executor's to report.
REPORTS = (Event.OK, Event.PICK_SLIP, Event.MISPLACE)
REPORT_LABELS = tuple(e.label for e in REPORTS)


def report_of(event: Event, action: int) -> Event:
    """The executor's report of one action with this outcome (see `report_codes`)."""
    return REPORTS[int(report_codes(event, action))]


def report_codes(event: np.ndarray, action: np.ndarray) -> np.ndarray:
    """The executor's reports of actions with these outcomes, as codes into `REPORTS`: a pick or place that
    failed in the simulator (nothing injected) reads as a slip or a misplace too, as does a cube dropped on
    the way; an invalid action changed nothing: ok."""
    event, action = np.asarray(event), np.asarray(action)
    code = np.zeros(event.shape, dtype=np.int64)
    is_pick = (action == PICK_A) | (action == PICK_B)
    code[(event == Event.PICK_SLIP) | ((event == Event.PHYSICAL_FAILURE) & is_pick)] = REPORTS.index(Event.PICK_SLIP)
    # A cube dropped on the way landed elsewhere too: the executor reports it as a misplace.
    landed_elsewhere = (event == Event.MISPLACE) | (event == Event.CARRY_DROP)
    code[landed_elsewhere | ((event == Event.PHYSICAL_FAILURE) & ~is_pick)] = REPORTS.index(Event.MISPLACE)
    return code


def validate_observation(obs: Any, grid_size: int, with_report: bool = False) -> tuple[int, ...]:
    """The observation as the 7 integers of `world.OBS_FIELDS` (with ``with_report``, an 8th: the code of
    ``last_report`` in `REPORTS`, which must then be present), or a ValueError naming the field."""
    if not isinstance(obs, dict):
        raise ValueError(f"observation must be a dict with keys {list(OBS_KEYS)}, got {type(obs).__name__}")
    missing = [k for k in OBS_KEYS if k not in obs]
    if missing:
        raise ValueError(f"observation is missing {missing}; required keys are {list(OBS_KEYS)}")
    extra = sorted(set(obs) - {*OBS_KEYS, REPORT_KEY})
    if extra:
        raise ValueError(f"observation has unknown keys {extra}; allowed keys are {[*OBS_KEYS, REPORT_KEY]}")
    report = ()
    if with_report:
        if REPORT_KEY not in obs:
            raise ValueError(
                f"observation is missing {REPORT_KEY!r} (one of {list(REPORT_LABELS)}): this planner was "
                "trained with encoding.failure_signal=true"
            )
        if obs[REPORT_KEY] not in REPORT_LABELS:
            raise ValueError(
                f"observation[{REPORT_KEY!r}]={obs[REPORT_KEY]!r} is not allowed; use one of {list(REPORT_LABELS)}"
            )
        report = (REPORT_LABELS.index(obs[REPORT_KEY]),)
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
    return (*cells["cube_a"], *cells["cube_b"], int(bool(grip)), *cells["temp"], *report)


def observation_dict(state: WorldState, report: Event = Event.OK) -> dict:
    """The planner observation of a world state (a held cube reports its last resting cell) and the
    executor's report of the action that led to it."""
    return {
        "cube_a": state.a,
        "cube_b": state.b,
        "gripper_full": state.held != NONE,
        "temp": state.temp,
        REPORT_KEY: report.label,
    }
