"""`src.task.world` for many episodes at once: the same dynamics on arrays of N states.

Python-level stepping of one episode costs ~10 us per step, which caps the scalar generator near
10k episodes/s. Here every step is a few NumPy operations over all N episodes.

The rules are `world`'s, written once more in array form; ``tests/test_batch_world.py`` checks,
state by state and branch by branch (slips, misplaces, invalid decisions, disturbances), that
each function returns what its `world` counterpart returns for the same random draws. The draws
themselves differ: the scalar code draws from ``rng`` as it goes, this code takes one uniform
array per draw, so a seed gives different (identically distributed) episodes in the two.

Shapes: see `BatchState`; N is the number of episodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from src.task.events import Event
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
)

DROP_DX, DROP_DY = np.array(DROP_OFFSETS).T


def step_draws(failures: FailureModel) -> int:
    """How many uniform rows one step of the world takes: two for the action (`apply_actions`), three for a
    disturbance, and four more for goal disturbances when ``disturb_goal_p`` is set (`disturb`)."""
    return 5 + (4 if failures.disturb_goal_p > 0.0 else 0)


@dataclass
class BatchState:
    """N episodes' `WorldState`s as arrays. Cells are flat indices ``x * grid_size + y`` [N], so that
    comparing cells is one integer comparison; ``held`` [N] is NONE/CUBE_A/CUBE_B."""

    grid_size: int
    a: np.ndarray
    b: np.ndarray
    temp: np.ndarray
    a0: np.ndarray
    b0: np.ndarray
    held: np.ndarray

    def __len__(self) -> int:
        return len(self.held)

    def xy(self, cell: np.ndarray) -> np.ndarray:
        """Flat cells [N] -> (x, y) pairs [N, 2]."""
        return np.stack(np.divmod(cell, self.grid_size), axis=-1)

    def observation(self) -> np.ndarray:
        """[N, 7] int: ax, ay, bx, by, gripper_full, tx, ty (`world.OBS_FIELDS`)."""
        g = self.grid_size
        return np.stack(
            [
                self.a // g,
                self.a % g,
                self.b // g,
                self.b % g,
                (self.held != NONE).astype(np.int64),
                self.temp // g,
                self.temp % g,
            ],
            axis=1,
        )

    def is_swapped(self) -> np.ndarray:
        """[N] bool: both cubes on the other's start cell and the gripper empty."""
        return (self.held == NONE) & (self.a == self.b0) & (self.b == self.a0)

    def take(self, idx: np.ndarray) -> BatchState:
        """The rows ``idx`` (an index array or a mask)."""
        return BatchState(
            self.grid_size, self.a[idx], self.b[idx], self.temp[idx], self.a0[idx], self.b0[idx], self.held[idx]
        )

    def row(self, i: int) -> WorldState:
        g = self.grid_size

        def cell(arr):
            return divmod(int(arr[i]), g)

        return WorldState(
            g, cell(self.a), cell(self.b), cell(self.temp), cell(self.a0), cell(self.b0), int(self.held[i])
        )

    @classmethod
    def from_states(cls, states: list[WorldState]) -> BatchState:
        g = states[0].grid_size

        def cells(name):
            return np.array([getattr(s, name)[0] * g + getattr(s, name)[1] for s in states], dtype=np.int64)

        return cls(
            g,
            cells("a"),
            cells("b"),
            cells("temp"),
            cells("a0"),
            cells("b0"),
            np.array([s.held for s in states], dtype=np.int64),
        )


def _pick_kth(mask: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ``mask`` [N, K]: (number of True entries, the column of the floor(u * count)-th).

    Uses the same index as ``rng.integers(count)`` given its uniform draw ``u`` in [0, 1).
    """
    csum = np.cumsum(mask, axis=1)
    count = csum[:, -1]
    k = np.minimum((u * count).astype(np.int64), np.maximum(count - 1, 0))
    col = (csum > k[:, None]).argmax(axis=1)
    return count, col


def sample_initial_states(n: int, grid_size: int, rng: np.random.Generator) -> BatchState:
    """Distinct cells for A, B and TEMP, uniformly over the grid (as `world.sample_initial_state`)."""
    cells = grid_size * grid_size
    i0 = rng.integers(cells, size=n)
    i1 = rng.integers(cells - 1, size=n)
    i2 = rng.integers(cells - 2, size=n)
    # Uniform over ordered distinct triples: skip the cells already taken.
    i1 = i1 + (i1 >= i0)
    lo, hi = np.minimum(i0, i1), np.maximum(i0, i1)
    i2 = i2 + (i2 >= lo)
    i2 = i2 + (i2 >= hi)
    return BatchState(grid_size, i0, i1, i2, i0.copy(), i1.copy(), np.full(n, NONE, dtype=np.int64))


def expert_actions(s: BatchState) -> tuple[np.ndarray, np.ndarray]:
    """`world.expert_action` for every row: action [N] and flat place cell [N] (-1 off Place)."""
    held_a, held_b = s.held == CUBE_A, s.held == CUBE_B
    b_on_a0 = s.b == s.a0
    pick = np.where(
        s.b == s.temp, np.where(s.a == s.a0, PICK_A, PICK_B), np.where(b_on_a0 | (s.a != s.temp), PICK_A, PICK_B)
    )
    action = np.where(held_a | held_b, PLACE, np.where((s.a == s.b0) & b_on_a0, END, pick))
    target_a = np.where(b_on_a0, s.b0, s.temp)
    target_a = np.where(target_a == s.b, s.b0, target_a)
    target_b = np.where(s.a != s.a0, s.a0, s.temp)
    place = np.where(held_a, target_a, np.where(held_b, target_b, -1))
    return action, place


def apply_actions(
    s: BatchState,
    action: np.ndarray,
    place_xy: np.ndarray,
    failures: FailureModel,
    u_fail: np.ndarray,
    u_choice: np.ndarray,
) -> tuple[BatchState, np.ndarray]:
    """`world.apply_action` for every row, given its two uniform draws in [0, 1).

    ``place_xy`` [N, 2] is the Place target (x, y); rows off Place may hold anything (-1).
    ``u_fail`` decides a slip, misplace or drop (as `world.place_landing` reads its first draw), ``u_choice``
    which free candidate cell a misplaced or dropped cube lands on. Returns the next state and `Event` values
    [N] (OK, PICK_SLIP, MISPLACE, CARRY_DROP, INVALID).
    """
    if np.any((action < 0) | (action > END)):
        raise ValueError(f"action must be one of {list(range(END + 1))}, got {np.unique(action).tolist()}")
    g = s.grid_size
    rows = np.arange(len(s))
    empty = s.held == NONE
    event = np.zeros(len(s), dtype=np.int64)

    is_pick = (action == PICK_A) | (action == PICK_B)
    event[is_pick & ~empty] = Event.INVALID
    slip = is_pick & empty & (u_fail < failures.pick_fail_p)
    event[slip] = Event.PICK_SLIP
    held = np.where(is_pick & empty & ~slip, np.where(action == PICK_A, CUBE_A, CUBE_B), s.held)

    px, py = place_xy[:, 0], place_xy[:, 1]
    place = px * g + py
    other = np.where(s.held == CUBE_A, s.b, s.a)
    on_grid = (px >= 0) & (px < g) & (py >= 0) & (py < g)
    is_place = action == PLACE
    bad_place = is_place & (empty | ~on_grid | (place == other))
    event[bad_place] = Event.INVALID
    placing = is_place & ~bad_place
    dest = place
    p = np.full(len(s), failures.place_fail_p)
    if failures.finish_fail_p is not None:
        finishing = np.where(s.held == CUBE_A, (place == s.b0) & (other == s.a0), (place == s.a0) & (other == s.b0))
        p = np.where(finishing, failures.finish_fail_p, p)
    fails = placing & (u_fail < p)
    drops = placing & ~fails & (u_fail < p + failures.carry_drop_p)

    def blocked_out(cand: np.ndarray, free: np.ndarray) -> np.ndarray:
        for cell in (other,) if failures.misplace_onto_special else (s.a0, s.b0, s.temp, other):
            free &= cand != cell[:, None]
        return free

    if fails.any():
        ddx, ddy = np.array(misplace_offsets(failures.misplace_radius)).T
        cx, cy = px[:, None] + ddx, py[:, None] + ddy  # [N, K]
        cand = cx * g + cy
        free = blocked_out(cand, (cx >= 0) & (cx < g) & (cy >= 0) & (cy < g))
        count, col = _pick_kth(free, np.zeros(len(s)) if failures.misplace_same_cell else u_choice)
        misplace = fails & (count > 0)
        event[misplace] = Event.MISPLACE
        dest = np.where(misplace, cand[rows, col], dest)
    if drops.any():
        source = np.where(s.held == CUBE_A, s.a, s.b)
        sx, sy = source // g, source % g
        t = (u_fail - p) / (failures.carry_drop_p or 1.0)
        # world.path_cell: floor(t * d + 0.5), the same float operations
        qx = sx + np.floor(t * (px - sx) + 0.5).astype(np.int64)
        qy = sy + np.floor(t * (py - sy) + 0.5).astype(np.int64)
        cx, cy = qx[:, None] + DROP_DX, qy[:, None] + DROP_DY  # [N, 9]
        cand = cx * g + cy
        free = blocked_out(cand, (cx >= 0) & (cx < g) & (cy >= 0) & (cy < g) & (cand != place[:, None]))
        count, col = _pick_kth(free, u_choice)
        dropped = drops & (count > 0)
        event[dropped] = Event.CARRY_DROP
        dest = np.where(dropped, cand[rows, col], dest)
    a = np.where(placing & (s.held == CUBE_A), dest, s.a)
    b = np.where(placing & (s.held == CUBE_B), dest, s.b)
    held = np.where(placing, NONE, held)
    return BatchState(g, a, b, s.temp, s.a0, s.b0, held), event


def _moved_to(s: BatchState, u_dest: np.ndarray) -> np.ndarray:
    """Per row, the flat cell ``u_dest`` picks among those that are neither cube's nor a key cell."""
    n, g = len(s), s.grid_size
    blocked = np.zeros((n, g * g), dtype=bool)
    rows = np.arange(n)
    for cell in (s.a0, s.b0, s.temp, s.a, s.b):
        blocked[rows, cell] = True
    return _pick_kth(~blocked, u_dest)[1]


def disturb(s: BatchState, failures: FailureModel, u: np.ndarray) -> tuple[BatchState, np.ndarray]:
    """`world.disturb` for every row, given its uniform draws ``u`` [step_draws - 2, N]: whether, which cube
    and where for ``disturb_p``; then, with ``disturb_goal_p``, whether A and B and where each goes. Returns
    (state, moved [N])."""
    n = len(s)
    moved = u[0] < failures.disturb_p if failures.disturb_p > 0 else np.zeros(n, dtype=bool)
    if moved.any():
        # Resting cubes in the order (A, B); with both resting, u[1] picks one of the two.
        move_a = np.where(s.held == NONE, u[1] < 0.5, s.held == CUBE_B)
        dest = _moved_to(s, u[2])
        s = BatchState(
            s.grid_size,
            np.where(moved & move_a, dest, s.a),
            np.where(moved & ~move_a, dest, s.b),
            s.temp,
            s.a0,
            s.b0,
            s.held,
        )
    if failures.disturb_goal_p > 0:
        for cube, u_hit, u_dest in ((CUBE_A, u[3], u[5]), (CUBE_B, u[4], u[6])):
            on_goal = (s.held != cube) & ((s.a == s.b0) if cube == CUBE_A else (s.b == s.a0))
            hit = on_goal & (u_hit < failures.disturb_goal_p)
            if hit.any():
                dest = _moved_to(s, u_dest)
                a = np.where(hit, dest, s.a) if cube == CUBE_A else s.a
                b = np.where(hit, dest, s.b) if cube == CUBE_B else s.b
                s = BatchState(s.grid_size, a, b, s.temp, s.a0, s.b0, s.held)
            moved = moved | hit
    return s, moved
