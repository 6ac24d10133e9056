"""The cubes world: state, transitions with failures and disturbances, and the expert, for any `TaskSpec`.

This module is the single source of truth for the task's dynamics. The dataset generator
(`src.data.generator`), the closed-loop grid world (`src.envs.grid`) and the arm's failure injection
(`src.envs.arm.env`) all step this code, so a planner evaluated in closed loop meets exactly the world
its training data came from.

Cells are integer pairs ``(x, y)`` with ``0 <= x, y < grid_size``. A state holds N cubes, each with its resting
cell, its start and its goal, and the TEMP cells; the swap is N = 2 with the goals swapped and one TEMP.

Timeline of one step: the planner sees an observation, chooses an action, the action is applied
(and may fail), then a disturbance may move a resting cube, and the next observation is read.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from src.task.events import Event
from src.task.spec import ObsLayout, TaskSpec

Cell = tuple[int, int]

# Action ids: the order is part of the checkpoint contract (the action head's classes). The swap's four keep their
# ids; picking cube i >= 2 of a bigger task is id i + 2, so that Place and End keep theirs whatever the cube count.
PICK_A, PICK_B, PLACE, END = 0, 1, 2, 3
ACTIONS = ("PickA", "PickB", "Place", "End")  # the swap's names of its four ids
NUM_ACTIONS = len(ACTIONS)  # the swap's action head

# Cube ids as used in ``WorldState.held``; the swap calls cube 0 A and cube 1 B.
NONE, CUBE_A, CUBE_B = -1, 0, 1

# The swap's observation layout: ax, ay, bx, by, gripper_full, tx, ty.
SWAP_LAYOUT = ObsLayout(2, 1, swap=True)
OBS_FIELDS = SWAP_LAYOUT.fields
OBS_DIM = len(OBS_FIELDS)

# The shortest possible swap episode: six nominal actions and End.
MIN_EPISODE_LEN = 7


def pick_action(cube: int) -> int:
    """The action id that picks cube ``cube``."""
    return cube if cube < 2 else cube + 2


def picked_cube(action):
    """The cube a pick action id picks (arrays too); meaningless for Place and End."""
    return (
        np.where(action < 2, action, action - 2)
        if isinstance(action, np.ndarray)
        else (action if action < 2 else action - 2)
    )


def is_pick(action) -> bool:
    return action != PLACE and action != END


def num_actions(slots: int) -> int:
    """The action head's classes for ``slots`` cubes: a pick per cube, Place and End."""
    return max(slots, 2) + 2


def min_episode_len(spec: TaskSpec) -> int:
    """The shortest episode a task can have: the swap's seven steps; a permute task's End alone (its goals may
    leave every cube home: ``goals=any``), else a pick and a place per cube that moves, and End."""
    if spec.is_swap:
        return MIN_EPISODE_LEN
    if spec.goals == "any":
        return 1
    if spec.goals == "derangement":
        return 2 * (min(spec.n_cubes) + 1) + 1
    return 2 * min(sum(t) + 1 for t in spec.goals) + 1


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
    - ``finish_fail_p``: the failure rate of the place that would complete the task (None: ``place_fail_p``);
    - ``disturb_goal_p``: after each action, each cube resting on its goal is moved by a person with this
      probability, on top of ``disturb_p`` (whose person moves any one resting cube).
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

    ``cubes`` are the cells the cubes rest on; a held cube keeps the cell it last rested on (that is what the
    robot observes). ``starts`` and ``goals`` are each cube's start and goal cells (the goals a permutation of the
    starts), ``temps`` the cells a cube may be parked on. The swap: two cubes A and B whose goals are each
    other's start, and one TEMP; ``a``, ``b``, ``a0``, ``b0`` and ``temp`` name its cells.
    """

    grid_size: int
    cubes: tuple[Cell, ...]
    starts: tuple[Cell, ...]
    goals: tuple[Cell, ...]
    temps: tuple[Cell, ...]
    held: int = NONE

    @classmethod
    def swap(cls, grid_size: int, a: Cell, b: Cell, temp: Cell, a0: Cell, b0: Cell, held: int = NONE) -> WorldState:
        """A swap state: A on ``a``, B on ``b``, with start cells ``a0`` and ``b0``."""
        return cls(grid_size, (a, b), (a0, b0), (b0, a0), (temp,), held)

    @property
    def n(self) -> int:
        return len(self.cubes)

    # The swap's names of its cells.
    @property
    def a(self) -> Cell:
        return self.cubes[0]

    @property
    def b(self) -> Cell:
        return self.cubes[1]

    @property
    def a0(self) -> Cell:
        return self.starts[0]

    @property
    def b0(self) -> Cell:
        return self.starts[1]

    @property
    def temp(self) -> Cell:
        return self.temps[0]

    def moved(self, cube: int, cell: Cell) -> WorldState:
        """This state with ``cube`` resting on ``cell``."""
        cubes = list(self.cubes)
        cubes[cube] = cell
        return replace(self, cubes=tuple(cubes))

    def observation(self, layout: ObsLayout = SWAP_LAYOUT) -> tuple[int, ...]:
        """The integers the planner sees, in ``layout``'s columns (the swap's 7 by default, `OBS_FIELDS`)."""
        if layout.swap:
            return (*self.a, *self.b, int(self.held != NONE), *self.temp)
        pad = [(-1, -1)] * (layout.slots - self.n)
        cubes = [v for c in (*self.cubes, *pad) for v in c]
        goals = [v for c in (*self.goals, *pad) for v in c]
        return (*cubes, self.held, *(v for t in self.temps for v in t), *goals)

    def resting(self) -> list[int]:
        """The cubes not held."""
        return [i for i in range(self.n) if i != self.held]

    def occupied(self, cell: Cell) -> bool:
        """A cube rests on ``cell`` (a held cube's last cell is free)."""
        return any(self.cubes[i] == cell for i in self.resting())

    def home(self, cube: int) -> bool:
        return self.held != cube and self.cubes[cube] == self.goals[cube]

    def is_solved(self) -> bool:
        """Every cube rests on its goal and the gripper is empty (the swap: both cubes swapped)."""
        return self.held == NONE and self.cubes == self.goals

    def key_cells(self) -> set[Cell]:
        """The start cells (which are the goals) and the TEMP cells."""
        return {*self.starts, *self.temps}


def sample_initial_state(spec: TaskSpec, grid_size: int, rng: np.random.Generator) -> WorldState:
    """Distinct cells for the cubes and the TEMP cells, uniformly over the grid, and the episode's goals
    (`TaskSpec.draw_permutation`); a task with several cube counts draws one first. The swap draws exactly its
    three cells (A, B, TEMP)."""
    n = spec.n_cubes[0] if len(spec.n_cubes) == 1 else spec.n_cubes[int(rng.integers(len(spec.n_cubes)))]
    flat = rng.choice(grid_size * grid_size, size=n + spec.n_temps, replace=False)
    cells = tuple(divmod(int(i), grid_size) for i in flat)
    starts, temps = cells[:n], cells[n:]
    perm = spec.draw_permutation(n, rng)
    return WorldState(grid_size, starts, starts, tuple(starts[j] for j in perm), temps)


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
    held = state.held
    others = {state.cubes[i] for i in state.resting()}
    finishing = place == state.goals[held] and all(state.home(i) for i in state.resting())
    p = failures.place_fail_p
    if finishing and failures.finish_fail_p is not None:
        p = failures.finish_fail_p
    r = rng.random()
    blocked = others if failures.misplace_onto_special else state.key_cells() | others
    if r < p:
        cand = [(place[0] + dx, place[1] + dy) for dx, dy in misplace_offsets(failures.misplace_radius)]
        free = _free(cand, blocked, state.grid_size)
        if free:
            return free[0 if failures.misplace_same_cell else int(rng.integers(len(free)))], Event.MISPLACE
    elif r < p + failures.carry_drop_p:
        x, y = path_cell(state.cubes[held], place, (r - p) / failures.carry_drop_p)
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
    (`place_landing`: by default a free 8-neighbour of its target that is not a key cell, a start or a
    TEMP). Decisions that are impossible in the state (pick while holding, pick of a cube the task does not
    have, place while empty, place on another cube, End) leave the state unchanged and return ``Event.INVALID``
    (``Event.OK`` for End).
    """
    if action == END:
        return state, Event.OK
    if action == PLACE:
        if state.held == NONE or place is None:
            return state, Event.INVALID
        if state.occupied(place) or not (0 <= place[0] < state.grid_size and 0 <= place[1] < state.grid_size):
            return state, Event.INVALID
        place, event = place_landing(state, place, rng, failures)
        return replace(state.moved(state.held, place), held=NONE), event
    if not (isinstance(action, int | np.integer) and action >= 0):
        raise ValueError(f"action must be an action id >= 0, got {action!r}")
    if state.held != NONE or picked_cube(action) >= state.n:
        return state, Event.INVALID
    if rng.random() < failures.pick_fail_p:
        return state, Event.PICK_SLIP
    return replace(state, held=picked_cube(action)), Event.OK


def _moved(state: WorldState, cube: int, rng: np.random.Generator) -> WorldState:
    """``cube`` moved to a random free cell that is no cube's cell and no key cell (a start or a TEMP)."""
    blocked = state.key_cells() | set(state.cubes)
    g = state.grid_size
    free = [(x, y) for x in range(g) for y in range(g) if (x, y) not in blocked]
    return state.moved(cube, free[int(rng.integers(len(free)))])


def disturb(state: WorldState, rng: np.random.Generator, failures: FailureModel) -> tuple[WorldState, bool]:
    """What a person does between actions: with probability ``disturb_p`` they move one resting cube (any) to a
    random free cell; then, with ``disturb_goal_p``, each cube resting on its goal is moved too.

    Destinations exclude every cube's cell and the key cells (starts, TEMP cells), so a disturbance never blocks a
    cell the plan needs; the expert still has to react to it. With ``disturb_goal_p`` set, a uniform and an
    ``integers`` are drawn per cube every step, whatever the state (the batched world draws them for every row).
    """
    moved = False
    if failures.disturb_p > 0.0 and rng.random() < failures.disturb_p:
        resting = state.resting()
        state, moved = _moved(state, resting[int(rng.integers(len(resting)))], rng), True
    if failures.disturb_goal_p > 0.0:
        hits = [rng.random() < failures.disturb_goal_p for _ in range(state.n)]
        for cube, hit in enumerate(hits):
            on_goal = state.home(cube)
            dest_draw = _moved(state, cube, rng)  # drawn whether or not it is used
            if hit and on_goal:
                state, moved = dest_draw, True
    return state, moved


def expert_action(state: WorldState, spec: TaskSpec | None = None) -> tuple[int, Cell | None]:
    """The expert policy: the next action and, for Place, its target cell (`swap_expert_action` for the swap,
    `chain_expert_action` for a permute task)."""
    if spec is None or spec.is_swap:
        return swap_expert_action(state)
    return chain_expert_action(state)


def swap_expert_action(state: WorldState) -> tuple[int, Cell | None]:
    """The paper's expert for the swap: the next action and, for Place, its target cell.

    It follows the nominal plan (A to TEMP, B to A's start, A to B's start) and recovers as in
    Listing 2 of the paper: a slipped pick is retried; a misplaced cube is picked and placed again where the plan
    wanted it. After a disturbance it resumes from whatever the state is.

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


def _flat(cell: Cell, grid_size: int) -> int:
    return cell[0] * grid_size + cell[1]


def chain_expert_action(state: WorldState) -> tuple[int, Cell | None]:
    """The expert of a permute task, reactive: the next action and, for Place, its target cell.

    Holding a cube: place it on its goal if no cube rests there, else on the first free TEMP (a state the expert
    itself never reaches with every TEMP taken gets the first free cell that is no key cell). Hand empty: End when
    every cube is home; else pick a cube whose goal is free, which follows the chain of a cycle opened on TEMP and
    brings back a cube a failure or a person put elsewhere; else every cube away from home sits on another's goal,
    and picking one of them opens a cycle (it goes to TEMP). Among several, the one on the lowest cell
    (``x * grid_size + y``), a choice that does not depend on how the cubes are numbered.
    """
    g = state.grid_size
    if state.held != NONE:
        goal = state.goals[state.held]
        if not state.occupied(goal):
            return PLACE, goal
        for temp in state.temps:
            if not state.occupied(temp):
                return PLACE, temp
        blocked = state.key_cells() | set(state.cubes)
        return PLACE, next((x, y) for x in range(g) for y in range(g) if (x, y) not in blocked)
    away = [i for i in range(state.n) if not state.home(i)]
    if not away:
        return END, None
    chain = [i for i in away if not state.occupied(state.goals[i])]
    cube = min(chain or away, key=lambda i: _flat(state.cubes[i], g))
    return pick_action(cube), None
