"""The swap-cubes world: state, transitions with failures and disturbances, and the expert.

This module is the single source of truth for the task's dynamics. The dataset generator
(`src.data.generator`), the closed-loop grid world (`src.envs.grid`) and the arm's failure injection
(`src.envs.arm.env`) all step this code, so a planner evaluated in closed loop meets exactly the world
its training data came from.

Cells are integer pairs ``(x, y)`` with ``0 <= x, y < grid_size``.

Timeline of one step: the planner sees an observation, chooses an action, the action is applied
(and may fail), then a disturbance may move a resting cube, and the next observation is read.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from src.task.events import Event

Cell = tuple[int, int]

# Action ids: the order is part of the checkpoint contract (the action head's classes).
PICK_A, PICK_B, PLACE, END = 0, 1, 2, 3
ACTIONS = ("PickA", "PickB", "Place", "End")
NUM_ACTIONS = len(ACTIONS)

# Cube ids as used in ``WorldState.held``.
NONE, CUBE_A, CUBE_B = -1, 0, 1

# Observation layout: ax, ay, bx, by, gripper_full, tx, ty.
OBS_FIELDS = ("ax", "ay", "bx", "by", "gripper_full", "tx", "ty")
OBS_DIM = len(OBS_FIELDS)

# The shortest possible episode: six nominal actions and End.
MIN_EPISODE_LEN = 7


@dataclass(frozen=True)
class FailureModel:
    """Probabilities of each failure kind and of a disturbance between actions."""

    pick_fail_p: float = 0.2
    place_fail_p: float = 0.2
    disturb_p: float = 0.0


def failure_model(
    failure_p: float, pick_fail_p: float | None = None, place_fail_p: float | None = None, disturb_p: float = 0.0
) -> FailureModel:
    """The one way a config's rates become a `FailureModel` (``data.*``, ``eval.*``, the rollout callback):
    ``failure_p`` for both kinds, unless ``pick_fail_p`` / ``place_fail_p`` override one."""
    pick = failure_p if pick_fail_p is None else pick_fail_p
    place = failure_p if place_fail_p is None else place_fail_p
    return FailureModel(pick, place, disturb_p)


@dataclass(frozen=True)
class WorldState:
    """The full state of one episode.

    ``a`` and ``b`` are the cells the cubes rest on; a held cube keeps the cell it last rested
    on (that is what the robot observes). ``a0``/``b0`` are the start cells, ``temp`` the swap cell.
    """

    grid_size: int
    a: Cell
    b: Cell
    temp: Cell
    a0: Cell
    b0: Cell
    held: int = NONE

    def observation(self) -> tuple[int, ...]:
        """The 7 integers the planner sees (see `OBS_FIELDS`)."""
        return (*self.a, *self.b, int(self.held != NONE), *self.temp)

    def is_swapped(self) -> bool:
        """Both cubes rest on the other's start cell and the gripper is empty."""
        return self.held == NONE and self.a == self.b0 and self.b == self.a0

    def key_cells(self) -> set[Cell]:
        return {self.a0, self.b0, self.temp}


def sample_initial_state(grid_size: int, rng: np.random.Generator) -> WorldState:
    """Distinct cells for A, B and TEMP, uniformly over the grid."""
    flat = rng.choice(grid_size * grid_size, size=3, replace=False)
    a, b, t = (divmod(int(i), grid_size) for i in flat)
    return WorldState(grid_size=grid_size, a=a, b=b, temp=t, a0=a, b0=b)


def neighbours(cell: Cell, grid_size: int) -> list[Cell]:
    """The up to 8 cells around ``cell`` on the grid, dx outer and dy inner (the order misplaces draw from)."""
    x, y = cell
    return [
        (x + dx, y + dy)
        for dx in (-1, 0, 1)
        for dy in (-1, 0, 1)
        if (dx or dy) and 0 <= x + dx < grid_size and 0 <= y + dy < grid_size
    ]


def apply_action(
    state: WorldState,
    action: int,
    place: Cell | None,
    rng: np.random.Generator,
    failures: FailureModel,
) -> tuple[WorldState, Event]:
    """Apply one planner decision; return the next state and what happened.

    A pick may slip (gripper stays empty, the cube stays where it was). A place may land on a
    free 8-neighbour of its target that is not a key cell (A/B start or TEMP). Decisions that are
    impossible in the state (pick while holding, place while empty, place on the other cube, End)
    leave the state unchanged and return ``Event.INVALID`` (``Event.OK`` for End).
    """
    if action in (PICK_A, PICK_B):
        if state.held != NONE:
            return state, Event.INVALID
        if rng.random() < failures.pick_fail_p:
            return state, Event.PICK_SLIP
        return replace(state, held=CUBE_A if action == PICK_A else CUBE_B), Event.OK
    if action == PLACE:
        if state.held == NONE or place is None:
            return state, Event.INVALID
        other = state.b if state.held == CUBE_A else state.a
        if place == other or not (0 <= place[0] < state.grid_size and 0 <= place[1] < state.grid_size):
            return state, Event.INVALID
        event = Event.OK
        if rng.random() < failures.place_fail_p:
            blocked = state.key_cells() | {other}
            free = [c for c in neighbours(place, state.grid_size) if c not in blocked]
            if free:
                place = free[int(rng.integers(len(free)))]
                event = Event.MISPLACE
        if state.held == CUBE_A:
            return replace(state, a=place, held=NONE), event
        return replace(state, b=place, held=NONE), event
    if action == END:
        return state, Event.OK
    raise ValueError(f"action must be one of {list(range(NUM_ACTIONS))}, got {action!r}")


def disturb(state: WorldState, rng: np.random.Generator, disturb_p: float) -> tuple[WorldState, bool]:
    """With probability ``disturb_p``, a person moves one resting cube to a random free cell.

    Destinations exclude both cubes' cells and the key cells (A/B start, TEMP), so a disturbance
    never blocks the cell the plan needs next; the expert still has to react to it.
    """
    if disturb_p <= 0.0 or rng.random() >= disturb_p:
        return state, False
    resting = [c for c in (CUBE_A, CUBE_B) if c != state.held]
    cube = resting[int(rng.integers(len(resting)))]
    blocked = state.key_cells() | {state.a, state.b}
    g = state.grid_size
    free = [(x, y) for x in range(g) for y in range(g) if (x, y) not in blocked]
    dest = free[int(rng.integers(len(free)))]
    if cube == CUBE_A:
        return replace(state, a=dest), True
    return replace(state, b=dest), True


def expert_action(state: WorldState) -> tuple[int, Cell | None]:
    """The expert policy: the next action and, for Place, its target cell.

    It follows the nominal plan (A to TEMP, B to A's start, A to B's start) and recovers as in
    Listing 2 of the paper: a slipped pick is retried; a misplaced cube is picked and placed again.
    After a disturbance it resumes from whatever the state is.
    """
    if state.held == CUBE_A:
        return PLACE, (state.b0 if state.b == state.a0 else state.temp)
    if state.held == CUBE_B:
        return PLACE, state.a0
    if state.a == state.b0 and state.b == state.a0:
        return END, None
    if state.b == state.a0 or state.a != state.temp:
        return PICK_A, None
    return PICK_B, None
