"""The planner's observation: a dict of integer cells, and its validation.

The swap (the paper's two cubes):

    {"cube_a": (x, y), "cube_b": (x, y), "gripper_full": bool, "temp": (x, y), "last_report": "ok"}

Any task of N cubes (`TaskSpec`, ``task=permute``):

    {"cubes": [(x, y), ...], "goals": [(x, y), ...], "temps": [(x, y), ...], "held": i or None, "last_report": "ok"}

A held cube reports the cell it last rested on, in every env. ``last_report`` is the executor's report of
the last action (one of `REPORT_LABELS`: ok, pick_slip, misplace; "ok" before the first); every env sends
it, and only a planner trained with ``encoding.failure_signal=true`` reads it (the paper's suggested
"other inputs like motion planner failures"). `validate_observation` turns a swap dict into the 7 integers of
`world.OBS_FIELDS`, `validate_cubes_observation` an N-cube dict into a row of its `ObsLayout` (each with the
report's code when asked), or raises a one-line ValueError naming the field.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from src.task.events import Event
from src.task.spec import MAX_CUBES, MIN_CUBES, ObsLayout, TaskSpec
from src.task.world import END, NONE, PLACE, WorldState

OBS_KEYS = ("cube_a", "cube_b", "gripper_full", "temp")
CELL_KEYS = ("cube_a", "cube_b", "temp")
CUBES_KEYS = ("cubes", "goals", "temps", "held")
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
    is_pick = (action >= 0) & (action != PLACE) & (action != END)
    code[(event == Event.PICK_SLIP) | ((event == Event.PHYSICAL_FAILURE) & is_pick)] = REPORTS.index(Event.PICK_SLIP)
    # A cube dropped on the way landed elsewhere too: the executor reports it as a misplace.
    landed_elsewhere = (event == Event.MISPLACE) | (event == Event.CARRY_DROP)
    code[landed_elsewhere | ((event == Event.PHYSICAL_FAILURE) & ~is_pick)] = REPORTS.index(Event.MISPLACE)
    return code


def _report(obs: dict, with_report: bool) -> tuple[int, ...]:
    if not with_report:
        return ()
    if REPORT_KEY not in obs:
        raise ValueError(
            f"observation is missing {REPORT_KEY!r} (one of {list(REPORT_LABELS)}): this planner was "
            "trained with encoding.failure_signal=true"
        )
    if obs[REPORT_KEY] not in REPORT_LABELS:
        raise ValueError(
            f"observation[{REPORT_KEY!r}]={obs[REPORT_KEY]!r} is not allowed; use one of {list(REPORT_LABELS)}"
        )
    return (REPORT_LABELS.index(obs[REPORT_KEY]),)


# isinstance with tuples of types: the planner checks a dozen cells per decision.
_PAIR_TYPES = (tuple, list, np.ndarray)
_INT_TYPES = (int, np.integer)
_BOOL_TYPES = (bool, np.bool_)


def _is_int(v) -> bool:
    return isinstance(v, _INT_TYPES) and not isinstance(v, _BOOL_TYPES)


def _cell(value, where: str, grid_size: int) -> tuple[int, int]:
    if not isinstance(value, _PAIR_TYPES) or len(value) != 2 or not (_is_int(value[0]) and _is_int(value[1])):
        raise ValueError(f"observation[{where}] must be a pair of ints (x, y), got {value!r}")
    x, y = int(value[0]), int(value[1])
    if not (0 <= x < grid_size and 0 <= y < grid_size):
        raise ValueError(f"observation[{where}]={value!r} is off the grid; x and y must be in [0, {grid_size - 1}]")
    return x, y


def _keys(obs: Any, required: tuple[str, ...]) -> None:
    if not isinstance(obs, dict):
        raise ValueError(f"observation must be a dict with keys {list(required)}, got {type(obs).__name__}")
    missing = [k for k in required if k not in obs]
    if missing:
        raise ValueError(f"observation is missing {missing}; required keys are {list(required)}")
    extra = sorted(set(obs) - {*required, REPORT_KEY})
    if extra:
        raise ValueError(f"observation has unknown keys {extra}; allowed keys are {[*required, REPORT_KEY]}")


def validate_observation(obs: Any, grid_size: int, with_report: bool = False) -> tuple[int, ...]:
    """A swap observation as the 7 integers of `world.OBS_FIELDS` (with ``with_report``, an 8th: the code of
    ``last_report`` in `REPORTS`, which must then be present), or a ValueError naming the field."""
    _keys(obs, OBS_KEYS)
    report = _report(obs, with_report)
    cells = {key: _cell(obs[key], repr(key), grid_size) for key in CELL_KEYS}
    grip = obs["gripper_full"]
    if not isinstance(grip, bool | np.bool_):
        raise ValueError(f"observation['gripper_full'] must be a bool, got {grip!r}")
    if cells["cube_a"] == cells["cube_b"]:
        raise ValueError(f"observation puts cube_a and cube_b on one cell {cells['cube_a']}; they must differ")
    return (*cells["cube_a"], *cells["cube_b"], int(bool(grip)), *cells["temp"], *report)


def validate_cubes_observation(
    obs: Any, grid_size: int, n_temps: int, slots: tuple[int, int] = (MIN_CUBES, MAX_CUBES), with_report: bool = False
) -> tuple[int, ...]:
    """An N-cube observation as a row of the permute `ObsLayout` with N slots (and the report's code, with
    ``with_report``), or a ValueError naming the field: ``slots`` is the (fewest, most) cubes the planner takes;
    the goals must be distinct cells, the cubes must rest on distinct cells, ``held`` a cube's index or None."""
    _keys(obs, CUBES_KEYS)
    report = _report(obs, with_report)
    lists = {}
    for key in ("cubes", "goals", "temps"):
        value = obs[key]
        if not isinstance(value, list | tuple | np.ndarray):
            raise ValueError(f"observation['{key}'] must be a list of (x, y) cells, got {value!r}")
        lists[key] = [_cell(c, f"'{key}'][{i}", grid_size) for i, c in enumerate(value)]
    cubes, goals, temps = lists["cubes"], lists["goals"], lists["temps"]
    lo, hi = slots
    if not lo <= len(cubes) <= hi:
        raise ValueError(f"observation has {len(cubes)} cubes; this planner takes {lo} to {hi}")
    if len(goals) != len(cubes):
        raise ValueError(f"observation has {len(goals)} goals for {len(cubes)} cubes; give one goal per cube")
    if len(temps) != n_temps:
        raise ValueError(f"observation has {len(temps)} temps; this planner was trained with {n_temps}")
    if len(set(goals)) != len(goals):
        raise ValueError(f"observation's goals {goals} repeat a cell; the goals are a permutation of the start cells")
    if len(set(cubes)) != len(cubes):
        twice = next(c for c in cubes if cubes.count(c) > 1)
        raise ValueError(f"observation puts two cubes on one cell {twice}; each cube rests on its own cell")
    held = obs["held"]
    if held is not None and (
        isinstance(held, bool | np.bool_) or not isinstance(held, int | np.integer) or not 0 <= held < len(cubes)
    ):
        raise ValueError(
            f"observation['held']={held!r} is not allowed; give a cube's index in [0, {len(cubes) - 1}] or None"
        )
    row = WorldState(grid_size, tuple(cubes), tuple(cubes), tuple(goals), tuple(temps), NONE if held is None else held)
    return (*row.observation(ObsLayout(len(cubes), n_temps)), *report)


def observation_dict(state: WorldState, report: Event = Event.OK, spec: TaskSpec | None = None) -> dict:
    """The planner observation of a world state (a held cube reports its last resting cell) and the
    executor's report of the action that led to it: the swap's dict, or the N-cube one."""
    if spec is None or spec.is_swap:
        return {
            "cube_a": state.a,
            "cube_b": state.b,
            "gripper_full": state.held != NONE,
            "temp": state.temp,
            REPORT_KEY: report.label,
        }
    return {
        "cubes": list(state.cubes),
        "goals": list(state.goals),
        "temps": list(state.temps),
        "held": None if state.held == NONE else state.held,
        REPORT_KEY: report.label,
    }
