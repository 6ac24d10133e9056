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

import math
from dataclasses import asdict, dataclass, fields, replace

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
    """Probabilities of each failure kind and of a disturbance between actions, and where failures put a cube.

    The first three are the paper's model (with disturbances, ours). The rest widen it; at their defaults
    the world draws exactly what it drew before they existed, so seeded data and records are unchanged:

    - ``misplace_radius``: a misplaced cube lands within this many cells (Chebyshev) of its target (1: the
      8 neighbours);
    - ``misplace_onto_special``: it may land on a start cell or TEMP (else those are excluded);
    - ``misplace_same_cell``: it always lands on the first free candidate, so repeated misplaces at one
      target land on the same wrong cell (an adversary's choice, not a random one);
    - ``carry_drop_p``: a place drops the cube on the way, near the straight path from its cell to the
      target (`Event.CARRY_DROP`); the gripper ends empty;
    - ``finish_fail_p``: the failure rate of the place that would complete the swap (None: ``place_fail_p``);
    - ``disturb_goal_p``: after each action, each cube resting on its goal is moved by a person with this
      probability, on top of ``disturb_p`` (whose person moves either resting cube).
    """

    pick_fail_p: float = 0.2
    place_fail_p: float = 0.2
    disturb_p: float = 0.0
    misplace_radius: int = 1
    misplace_onto_special: bool = False
    misplace_same_cell: bool = False
    carry_drop_p: float = 0.0
    finish_fail_p: float | None = None
    disturb_goal_p: float = 0.0

    def settings(self) -> dict:
        """The fields as a dict, the widening ones only where set: what a dataset's cache key and an MLflow
        dataset input record, so that keys from before the widening stay as they were."""
        defaults = FailureModel()
        return {k: v for k, v in asdict(self).items() if k not in WIDE_FIELDS or v != getattr(defaults, k)}


# The widening fields of `FailureModel`, as config keys (data.*, eval.failures.*, the rollout callback).
WIDE_FIELDS = tuple(f.name for f in fields(FailureModel)[3:])


def failure_model(
    failure_p: float,
    pick_fail_p: float | None = None,
    place_fail_p: float | None = None,
    disturb_p: float = 0.0,
    **wide,
) -> FailureModel:
    """The one way a config's rates become a `FailureModel` (``data.*``, ``eval.*``, the rollout callback):
    ``failure_p`` for both kinds, unless ``pick_fail_p`` / ``place_fail_p`` override one; ``wide``: any of
    `WIDE_FIELDS` (None keeps the default)."""
    pick = failure_p if pick_fail_p is None else pick_fail_p
    place = failure_p if place_fail_p is None else place_fail_p
    unknown = set(wide) - set(WIDE_FIELDS)
    if unknown:
        raise TypeError(f"unknown failure settings {sorted(unknown)}; allowed: {list(WIDE_FIELDS)}")
    return FailureModel(pick, place, disturb_p, **{k: v for k, v in wide.items() if v is not None})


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
    return _free([(cell[0] + dx, cell[1] + dy) for dx, dy in misplace_offsets(1)], set(), grid_size)


def misplace_offsets(radius: int) -> list[tuple[int, int]]:
    """The (dx, dy) a misplace may move a cube by: the cells within ``radius`` (Chebyshev) but not the target,
    dx outer and dy inner (the order misplaces draw from; radius 1 gives `neighbours`' order)."""
    r = range(-radius, radius + 1)
    return [(dx, dy) for dx in r for dy in r if dx or dy]


# Around the point of the path where a carried cube drops: that cell and its 8 neighbours, dx outer, dy inner.
DROP_OFFSETS = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]


def path_cell(source: Cell, target: Cell, t: float) -> Cell:
    """The cell a fraction ``t`` in [0, 1) of the way along the straight line from ``source`` to ``target``."""
    return (
        source[0] + math.floor(t * (target[0] - source[0]) + 0.5),
        source[1] + math.floor(t * (target[1] - source[1]) + 0.5),
    )


def _free(cells, blocked: set[Cell], grid_size: int) -> list[Cell]:
    return [c for c in cells if 0 <= c[0] < grid_size and 0 <= c[1] < grid_size and c not in blocked]


def place_landing(
    state: WorldState, place: Cell, rng: np.random.Generator, failures: FailureModel
) -> tuple[Cell, Event]:
    """Where the held cube lands when placed on ``place`` (a valid target), and the event: OK on the target, a
    MISPLACE within ``misplace_radius`` of it, or a CARRY_DROP near the path. One uniform draw decides which
    (misplace below the place's failure rate, a drop in the ``carry_drop_p`` above it); a second (``integers``)
    picks the cell among the free candidates, and a drop reuses the first, rescaled, for the point of the path.
    The arm's injection (`src.envs.arm.primitives`) calls this too."""
    held_cell, other = (state.a, state.b) if state.held == CUBE_A else (state.b, state.a)
    finishing = place == (state.b0 if state.held == CUBE_A else state.a0) and other == (
        state.a0 if state.held == CUBE_A else state.b0
    )
    p = failures.place_fail_p
    if finishing and failures.finish_fail_p is not None:
        p = failures.finish_fail_p
    r = rng.random()
    blocked = {other} if failures.misplace_onto_special else state.key_cells() | {other}
    if r < p:
        cand = [(place[0] + dx, place[1] + dy) for dx, dy in misplace_offsets(failures.misplace_radius)]
        free = _free(cand, blocked, state.grid_size)
        if free:
            return free[0 if failures.misplace_same_cell else int(rng.integers(len(free)))], Event.MISPLACE
    elif r < p + failures.carry_drop_p:
        x, y = path_cell(held_cell, place, (r - p) / failures.carry_drop_p)
        free = _free([(x + dx, y + dy) for dx, dy in DROP_OFFSETS], blocked | {place}, state.grid_size)
        if free:
            return free[int(rng.integers(len(free)))], Event.CARRY_DROP
    return place, Event.OK


def apply_action(
    state: WorldState,
    action: int,
    place: Cell | None,
    rng: np.random.Generator,
    failures: FailureModel,
) -> tuple[WorldState, Event]:
    """Apply one planner decision; return the next state and what happened.

    A pick may slip (gripper stays empty, the cube stays where it was). A place may land elsewhere
    (`place_landing`: by default a free 8-neighbour of its target that is not a key cell, A/B start or
    TEMP). Decisions that are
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
        place, event = place_landing(state, place, rng, failures)
        if state.held == CUBE_A:
            return replace(state, a=place, held=NONE), event
        return replace(state, b=place, held=NONE), event
    if action == END:
        return state, Event.OK
    raise ValueError(f"action must be one of {list(range(NUM_ACTIONS))}, got {action!r}")


def _moved(state: WorldState, cube: int, rng: np.random.Generator) -> WorldState:
    """``cube`` moved to a random free cell that is neither cube's nor a key cell (A/B start, TEMP)."""
    blocked = state.key_cells() | {state.a, state.b}
    g = state.grid_size
    free = [(x, y) for x in range(g) for y in range(g) if (x, y) not in blocked]
    dest = free[int(rng.integers(len(free)))]
    return replace(state, a=dest) if cube == CUBE_A else replace(state, b=dest)


def disturb(state: WorldState, rng: np.random.Generator, failures: FailureModel) -> tuple[WorldState, bool]:
    """What a person does between actions: with probability ``disturb_p`` they move one resting cube (either)
    to a random free cell; then, with ``disturb_goal_p``, each cube resting on its goal is moved too.

    Destinations exclude both cubes' cells and the key cells (A/B start, TEMP), so a disturbance
    never blocks the cell the plan needs next; the expert still has to react to it. With ``disturb_goal_p``
    set, two uniforms and two ``integers`` are drawn every step, whatever the state (the batched world
    draws them for every row).
    """
    moved = False
    if failures.disturb_p > 0.0 and rng.random() < failures.disturb_p:
        resting = [c for c in (CUBE_A, CUBE_B) if c != state.held]
        state, moved = _moved(state, resting[int(rng.integers(len(resting)))], rng), True
    if failures.disturb_goal_p > 0.0:
        hits = [rng.random() < failures.disturb_goal_p for _ in (CUBE_A, CUBE_B)]
        for cube, hit in zip((CUBE_A, CUBE_B), hits, strict=True):
            on_goal = state.held != cube and (state.a == state.b0 if cube == CUBE_A else state.b == state.a0)
            dest_draw = _moved(state, cube, rng)  # drawn whether or not it is used
            if hit and on_goal:
                state, moved = dest_draw, True
    return state, moved


def expert_action(state: WorldState) -> tuple[int, Cell | None]:
    """The expert policy: the next action and, for Place, its target cell.

    It follows the nominal plan (A to TEMP, B to A's start, A to B's start) and recovers as in
    Listing 2 of the paper: a slipped pick is retried; a misplaced cube is picked and placed again.
    After a disturbance it resumes from whatever the state is.

    A cell the plan needs can hold the other cube only in the widened failure model (`FailureModel`: B
    dropped or misplaced onto TEMP, A on A's start while B is held). Then A goes to B's start instead of
    TEMP, B to TEMP instead of A's start, and with B on TEMP, B moves first unless A still sits on A's
    start. These rules never fire in the paper's model, so its expert data are unchanged.
    """
    if state.held == CUBE_A:
        target = state.b0 if state.b == state.a0 else state.temp
        return PLACE, (state.b0 if target == state.b else target)
    if state.held == CUBE_B:
        return PLACE, (state.a0 if state.a != state.a0 else state.temp)
    if state.a == state.b0 and state.b == state.a0:
        return END, None
    if state.b == state.temp:
        return (PICK_A if state.a == state.a0 else PICK_B), None
    if state.b == state.a0 or state.a != state.temp:
        return PICK_A, None
    return PICK_B, None
