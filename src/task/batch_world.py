"""`src.task.world` for many episodes at once: the same dynamics on arrays of B states.

Python-level stepping of one episode costs ~10 us per step, which caps the scalar generator near
10k episodes/s. Here every step is a few NumPy operations over all B episodes.

The rules are `world`'s, written once more in array form; ``tests/test_batch_world.py`` checks,
state by state and branch by branch (slips, misplaces, invalid decisions, disturbances, both experts), that
each function returns what its `world` counterpart returns for the same random draws. The draws
themselves differ: the scalar code draws from ``rng`` as it goes, this code takes one uniform
array per draw, so a seed gives different (identically distributed) episodes in the two.

Shapes: see `BatchState`; B is the number of episodes, K the cube slots, T the TEMP cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from src.task.events import Event
from src.task.spec import ObsLayout, TaskSpec, permutation_of_type
from src.task.world import (
    CUBE_A,
    CUBE_B,
    DROP_OFFSETS,
    END,
    NONE,
    PICK_A,
    PICK_B,
    PLACE,
    FailureModel,
    WorldState,
    misplace_offsets,
    pick_action,
    picked_cube,
)

DROP_DX, DROP_DY = np.array(DROP_OFFSETS).T
ABSENT = -1  # the cell of a slot without a cube


def step_draws(failures: FailureModel, slots: int = 2) -> int:
    """How many uniform rows one step of the world takes: two for the action (`apply_actions`), three for a
    disturbance, and two per cube slot more for goal disturbances when ``disturb_goal_p`` is set (`disturb`)."""
    return 5 + (2 * slots if failures.disturb_goal_p > 0.0 else 0)


@dataclass
class BatchState:
    """B episodes' `WorldState`s as arrays. Cells are flat indices ``x * grid_size + y``, so that comparing cells
    is one integer comparison: ``cubes``, ``starts`` and ``goals`` [B, K] (-1 in the slots past each episode's
    ``n`` [B] cubes), ``temps`` [B, T]; ``held`` [B] is a slot or NONE."""

    grid_size: int
    cubes: np.ndarray
    starts: np.ndarray
    goals: np.ndarray
    temps: np.ndarray
    held: np.ndarray
    n: np.ndarray

    def __len__(self) -> int:
        return len(self.held)

    @property
    def slots(self) -> int:
        return self.cubes.shape[1]

    @property
    def present(self) -> np.ndarray:
        """[B, K] bool: the slot holds a cube."""
        return np.arange(self.slots)[None, :] < self.n[:, None]

    def resting(self) -> np.ndarray:
        """[B, K] bool: a cube rests in the slot (present and not held)."""
        return self.present & (np.arange(self.slots)[None, :] != self.held[:, None])

    def xy(self, cell: np.ndarray) -> np.ndarray:
        """Flat cells [...] -> (x, y) pairs [..., 2]."""
        return np.stack(np.divmod(cell, self.grid_size), axis=-1)

    def observation(self, layout: ObsLayout) -> np.ndarray:
        """[B, layout.width] int: each row's `WorldState.observation` in ``layout``'s columns."""
        g = self.grid_size
        if layout.swap:
            a, b, t = self.cubes[:, 0], self.cubes[:, 1], self.temps[:, 0]
            grip = (self.held != NONE).astype(np.int64)
            return np.stack([a // g, a % g, b // g, b % g, grip, t // g, t % g], axis=1)
        pad = layout.slots - self.slots
        cubes = np.pad(self.cubes, ((0, 0), (0, pad)), constant_values=ABSENT)
        goals = np.pad(self.goals, ((0, 0), (0, pad)), constant_values=ABSENT)

        def xy(cells):  # [B, k] -> [B, 2k], -1 for absent cells
            pairs = np.where(cells[..., None] >= 0, self.xy(np.maximum(cells, 0)), ABSENT)
            return pairs.reshape(len(cells), -1)

        return np.concatenate([xy(cubes), self.held[:, None], xy(self.temps), xy(goals)], axis=1)

    def is_solved(self) -> np.ndarray:
        """[B] bool: every cube on its goal and the gripper empty."""
        return (self.held == NONE) & np.all(~self.present | (self.cubes == self.goals), axis=1)

    def take(self, idx: np.ndarray) -> BatchState:
        """The rows ``idx`` (an index array or a mask)."""
        return BatchState(
            self.grid_size,
            self.cubes[idx],
            self.starts[idx],
            self.goals[idx],
            self.temps[idx],
            self.held[idx],
            self.n[idx],
        )

    def with_cubes(self, cubes: np.ndarray, held: np.ndarray | None = None) -> BatchState:
        return BatchState(
            self.grid_size, cubes, self.starts, self.goals, self.temps, self.held if held is None else held, self.n
        )

    def row(self, i: int) -> WorldState:
        g, n = self.grid_size, int(self.n[i])

        def cells(arr):
            return tuple(divmod(int(c), g) for c in arr[i, :n])

        temps = tuple(divmod(int(c), g) for c in self.temps[i])
        return WorldState(g, cells(self.cubes), cells(self.starts), cells(self.goals), temps, int(self.held[i]))

    @classmethod
    def from_states(cls, states: list[WorldState], slots: int | None = None) -> BatchState:
        g = states[0].grid_size
        k = slots or max(s.n for s in states)

        def flat(cells, width):
            return [c[0] * g + c[1] for c in cells] + [ABSENT] * (width - len(cells))

        def stack(name, width):
            return np.array([flat(getattr(s, name), width) for s in states], dtype=np.int64)

        return cls(
            g,
            stack("cubes", k),
            stack("starts", k),
            stack("goals", k),
            stack("temps", len(states[0].temps)),
            np.array([s.held for s in states], dtype=np.int64),
            np.array([s.n for s in states], dtype=np.int64),
        )


def _pick_kth(mask: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ``mask`` [B, M]: (number of True entries, the column of the floor(u * count)-th).

    Uses the same index as ``rng.integers(count)`` given its uniform draw ``u`` in [0, 1).
    """
    csum = np.cumsum(mask, axis=1)
    count = csum[:, -1]
    k = np.minimum((u * count).astype(np.int64), np.maximum(count - 1, 0))
    col = (csum > k[:, None]).argmax(axis=1)
    return count, col


def _distinct_cells(rng: np.random.Generator, rows: int, cells: int, m: int) -> np.ndarray:
    """[rows, m] distinct flat cells, uniform over ordered m-tuples: each draw skips the cells already taken."""
    taken = np.empty((rows, 0), dtype=np.int64)
    for j in range(m):
        x = rng.integers(cells - j, size=rows)
        for prev in np.sort(taken, axis=1).T:  # ascending, so that each skip sees the ones below it
            x = x + (x >= prev)
        taken = np.concatenate([taken, x[:, None]], axis=1)
    return taken


def draw_permutations(spec: TaskSpec, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """[B, K] goal permutations, one per row of ``n`` cubes (the slots past n map to themselves), as
    `TaskSpec.draw_permutation` draws them (other draws, the same distribution)."""
    rows, k = len(n), spec.n_max
    if spec.is_swap:
        return np.tile(np.array([1, 0]), (rows, 1))
    present = np.arange(k)[None, :] < n[:, None]
    if isinstance(spec.goals, str):
        perm = np.tile(np.arange(k), (rows, 1))
        redraw = np.ones(rows, dtype=bool)
        while redraw.any():
            keys = np.where(present[redraw], rng.random((int(redraw.sum()), k)), np.inf)
            perm[redraw] = np.argsort(keys, axis=1, kind="stable")
            if spec.goals == "any":
                break
            redraw = np.any(present & (perm == np.arange(k)[None, :]), axis=1)
        return perm
    perm = np.tile(np.arange(k), (rows, 1))
    for r in range(rows):
        fitting = [t for t in spec.goals if sum(t) <= n[r]]
        cycle_type = fitting[int(rng.integers(len(fitting)))]
        perm[r, : n[r]] = permutation_of_type(cycle_type, rng.permutation(int(n[r])))
    return perm


def sample_initial_states(spec: TaskSpec, episodes: int, grid_size: int, rng: np.random.Generator) -> BatchState:
    """Distinct cells for the cubes and the TEMP cells, uniformly over the grid, the cube counts and the goals
    (as `world.sample_initial_state`; for the swap its three cells, A, B and TEMP)."""
    k, t = spec.n_max, spec.n_temps
    cells = _distinct_cells(rng, episodes, grid_size * grid_size, k + t)
    if len(spec.n_cubes) == 1:
        n = np.full(episodes, spec.n_cubes[0], dtype=np.int64)
    else:
        n = np.asarray(spec.n_cubes, dtype=np.int64)[rng.integers(len(spec.n_cubes), size=episodes)]
    present = np.arange(k)[None, :] < n[:, None]
    starts = np.where(present, cells[:, :k], ABSENT)
    perm = draw_permutations(spec, n, rng)
    goals = np.where(present, np.take_along_axis(starts, perm, axis=1), ABSENT)
    held = np.full(episodes, NONE, dtype=np.int64)
    return BatchState(grid_size, starts.copy(), starts, goals, cells[:, k:], held, n)


def expert_actions(s: BatchState, spec: TaskSpec | None = None) -> tuple[np.ndarray, np.ndarray]:
    """`world.expert_action` for every row: action [B] and flat place cell [B] (-1 off Place)."""
    if spec is None or spec.is_swap:
        return _swap_expert_actions(s)
    return _chain_expert_actions(s)


def _swap_expert_actions(s: BatchState) -> tuple[np.ndarray, np.ndarray]:
    """`world.swap_expert_action` for every row."""
    a, b, a0, b0, temp = s.cubes[:, 0], s.cubes[:, 1], s.starts[:, 0], s.starts[:, 1], s.temps[:, 0]
    held_a, held_b = s.held == CUBE_A, s.held == CUBE_B
    b_on_a0 = b == a0
    pick = np.where(b == temp, np.where(a == a0, PICK_A, PICK_B), np.where(b_on_a0 | (a != temp), PICK_A, PICK_B))
    action = np.where(held_a | held_b, PLACE, np.where((a == b0) & b_on_a0, END, pick))
    target_a = np.where(b_on_a0, b0, temp)
    target_a = np.where(target_a == b, b0, target_a)
    target_b = np.where(a != a0, a0, temp)
    place = np.where(held_a, target_a, np.where(held_b, target_b, -1))
    return action, place


def _occupied(s: BatchState, cells: np.ndarray) -> np.ndarray:
    """[B, M] bool: a cube rests on each of ``cells`` [B, M]."""
    resting = np.where(s.resting(), s.cubes, ABSENT - 1)  # never equal to a cell
    return np.any(cells[:, :, None] == resting[:, None, :], axis=2)


def _first_free_cell(s: BatchState) -> np.ndarray:
    """[B] the lowest flat cell that is no cube's cell and no key cell (the chain expert's last resort)."""
    blocked = np.zeros((len(s), s.grid_size**2), dtype=bool)
    rows = np.arange(len(s))[:, None]
    for cells in (s.starts, s.temps, s.cubes):
        blocked[np.broadcast_to(rows, cells.shape)[cells >= 0], cells[cells >= 0]] = True
    return np.argmax(~blocked, axis=1)


def _chain_expert_actions(s: BatchState) -> tuple[np.ndarray, np.ndarray]:
    """`world.chain_expert_action` for every row."""
    rows, k = np.arange(len(s)), s.slots
    goal_taken = _occupied(s, s.goals)
    home = s.present & (np.arange(k)[None, :] != s.held[:, None]) & (s.cubes == s.goals)
    away = s.present & ~home
    chain = away & ~goal_taken
    choose = np.where(chain.any(axis=1)[:, None], chain, away)
    cube = np.argmin(np.where(choose, s.cubes, np.iinfo(np.int64).max), axis=1)
    holding = s.held != NONE
    h = np.where(holding, s.held, 0)
    temp_free = ~_occupied(s, s.temps)
    first_temp = s.temps[rows, np.argmax(temp_free, axis=1)]
    place = np.where(
        ~goal_taken[rows, h],
        s.goals[rows, h],
        np.where(temp_free.any(axis=1), first_temp, _first_free_cell(s)),
    )
    action = np.where(holding, PLACE, np.where(away.any(axis=1), pick_action_array(cube), END))
    return action, np.where(holding, place, -1)


def pick_action_array(cube: np.ndarray) -> np.ndarray:
    """`world.pick_action` of each cube."""
    return np.where(cube < 2, cube, cube + 2)


def apply_actions(
    s: BatchState,
    action: np.ndarray,
    place_xy: np.ndarray,
    failures: FailureModel,
    u_fail: np.ndarray,
    u_choice: np.ndarray,
) -> tuple[BatchState, np.ndarray]:
    """`world.apply_action` for every row, given its two uniform draws in [0, 1).

    ``place_xy`` [B, 2] is the Place target (x, y); rows off Place may hold anything (-1).
    ``u_fail`` decides a slip, misplace or drop (as `world.place_landing` reads its first draw), ``u_choice``
    which free candidate cell a misplaced or dropped cube lands on. Returns the next state and `Event` values
    [B] (OK, PICK_SLIP, MISPLACE, CARRY_DROP, INVALID).
    """
    if np.any(action < 0):
        raise ValueError(f"action must be action ids >= 0, got {np.unique(action).tolist()}")
    g, k = s.grid_size, s.slots
    rows = np.arange(len(s))
    empty = s.held == NONE
    event = np.zeros(len(s), dtype=np.int64)

    is_pick = (action != PLACE) & (action != END)
    cube = picked_cube(action)
    valid_pick = is_pick & empty & (cube < s.n)
    event[is_pick & ~valid_pick] = Event.INVALID
    slip = valid_pick & (u_fail < failures.pick_fail_p)
    event[slip] = Event.PICK_SLIP
    held = np.where(valid_pick & ~slip, cube, s.held)

    px, py = place_xy[:, 0], place_xy[:, 1]
    place = px * g + py
    on_grid = (px >= 0) & (px < g) & (py >= 0) & (py < g)
    is_place = action == PLACE
    bad_place = is_place & (empty | ~on_grid | _occupied(s, place[:, None])[:, 0])
    event[bad_place] = Event.INVALID
    placing = is_place & ~bad_place
    h = np.where(empty, 0, s.held)  # the held slot (any slot where none is held: those rows are not placing)
    dest = place
    p = np.full(len(s), failures.place_fail_p)
    if failures.finish_fail_p is not None:
        others_home = np.all(~s.resting() | (s.cubes == s.goals), axis=1)
        p = np.where((place == s.goals[rows, h]) & others_home, failures.finish_fail_p, p)
    fails = placing & (u_fail < p)
    drops = placing & ~fails & (u_fail < p + failures.carry_drop_p)
    resting = np.where(s.resting(), s.cubes, ABSENT - 1)
    blocked = resting if failures.misplace_onto_special else np.concatenate([s.starts, s.temps, resting], axis=1)

    def blocked_out(cand: np.ndarray, free: np.ndarray) -> np.ndarray:
        return free & ~np.any(cand[:, :, None] == blocked[:, None, :], axis=2)

    if fails.any():
        ddx, ddy = np.array(misplace_offsets(failures.misplace_radius)).T
        cx, cy = px[:, None] + ddx, py[:, None] + ddy  # [B, M]
        cand = cx * g + cy
        free = blocked_out(cand, (cx >= 0) & (cx < g) & (cy >= 0) & (cy < g))
        count, col = _pick_kth(free, np.zeros(len(s)) if failures.misplace_same_cell else u_choice)
        misplace = fails & (count > 0)
        event[misplace] = Event.MISPLACE
        dest = np.where(misplace, cand[rows, col], dest)
    if drops.any():
        source = s.cubes[rows, h]
        sx, sy = source // g, source % g
        t = (u_fail - p) / (failures.carry_drop_p or 1.0)
        # world.path_cell: floor(t * d + 0.5), the same float operations
        qx = sx + np.floor(t * (px - sx) + 0.5).astype(np.int64)
        qy = sy + np.floor(t * (py - sy) + 0.5).astype(np.int64)
        cx, cy = qx[:, None] + DROP_DX, qy[:, None] + DROP_DY  # [B, 9]
        cand = cx * g + cy
        free = blocked_out(cand, (cx >= 0) & (cx < g) & (cy >= 0) & (cy < g) & (cand != place[:, None]))
        count, col = _pick_kth(free, u_choice)
        dropped = drops & (count > 0)
        event[dropped] = Event.CARRY_DROP
        dest = np.where(dropped, cand[rows, col], dest)
    landed = placing[:, None] & (np.arange(k)[None, :] == h[:, None])
    cubes = np.where(landed, dest[:, None], s.cubes)
    held = np.where(placing, NONE, held)
    return s.with_cubes(cubes, held), event


def _moved_to(s: BatchState, u_dest: np.ndarray) -> np.ndarray:
    """Per row, the flat cell ``u_dest`` picks among those that are no cube's cell and no key cell."""
    n, g = len(s), s.grid_size
    blocked = np.zeros((n, g * g), dtype=bool)
    rows = np.arange(n)[:, None]
    for cells in (s.starts, s.temps, s.cubes):
        ok = cells >= 0
        blocked[np.broadcast_to(rows, cells.shape)[ok], cells[ok]] = True
    return _pick_kth(~blocked, u_dest)[1]


def disturb(s: BatchState, failures: FailureModel, u: np.ndarray) -> tuple[BatchState, np.ndarray]:
    """`world.disturb` for every row, given its uniform draws ``u`` [step_draws - 2, B]: whether, which resting
    cube and where for ``disturb_p``; then, with ``disturb_goal_p``, whether each slot's cube is moved and where
    (a row per slot each). Returns (state, moved [B])."""
    n, k = len(s), s.slots
    moved = u[0] < failures.disturb_p if failures.disturb_p > 0 else np.zeros(n, dtype=bool)
    if moved.any():
        _, which = _pick_kth(s.resting(), u[1])  # the resting cubes in slot order; u[1] picks one
        dest = _moved_to(s, u[2])
        hit = moved[:, None] & (np.arange(k)[None, :] == which[:, None])
        s = s.with_cubes(np.where(hit, dest[:, None], s.cubes))
    if failures.disturb_goal_p > 0:
        for cube in range(k):
            on_goal = s.present[:, cube] & (s.held != cube) & (s.cubes[:, cube] == s.goals[:, cube])
            hit = on_goal & (u[3 + cube] < failures.disturb_goal_p)
            if hit.any():
                dest = _moved_to(s, u[3 + k + cube])
                cubes = s.cubes.copy()
                cubes[:, cube] = np.where(hit, dest, cubes[:, cube])
                s = s.with_cubes(cubes)
            moved = moved | hit
    return s, moved


__all__ = [
    "ABSENT",
    "BatchState",
    "apply_actions",
    "disturb",
    "draw_permutations",
    "expert_actions",
    "pick_action",
    "pick_action_array",
    "sample_initial_states",
    "step_draws",
]
