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
from src.task.world import CUBE_A, CUBE_B, END, NONE, PICK_A, PICK_B, PLACE, FailureModel, WorldState

# The 8 neighbours in the order `world.neighbours` lists them (dx outer, dy inner).
NEIGHBOUR_DX, NEIGHBOUR_DY = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy]).T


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
    action = np.where(
        held_a | held_b,
        PLACE,
        np.where((s.a == s.b0) & b_on_a0, END, np.where(b_on_a0 | (s.a != s.temp), PICK_A, PICK_B)),
    )
    place = np.where(held_a, np.where(b_on_a0, s.b0, s.temp), np.where(held_b, s.a0, -1))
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
    ``u_fail`` decides a slip or misplace (``< pick_fail_p`` / ``place_fail_p``), ``u_choice`` which
    free neighbour a misplaced cube lands on. Returns the next state and `Event` values [N] (OK,
    PICK_SLIP, MISPLACE, INVALID).
    """
    if np.any((action < 0) | (action > END)):
        raise ValueError(f"action must be one of {list(range(END + 1))}, got {np.unique(action).tolist()}")
    g = s.grid_size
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
    fails = placing & (u_fail < failures.place_fail_p)
    if fails.any():
        cx, cy = px[:, None] + NEIGHBOUR_DX, py[:, None] + NEIGHBOUR_DY  # [N, 8]
        cand = cx * g + cy
        free = (cx >= 0) & (cx < g) & (cy >= 0) & (cy < g)
        for blocked in (s.a0, s.b0, s.temp, other):
            free &= cand != blocked[:, None]
        count, col = _pick_kth(free, u_choice)
        misplace = fails & (count > 0)
        event[misplace] = Event.MISPLACE
        dest = np.where(misplace, cand[np.arange(len(s)), col], place)
    a = np.where(placing & (s.held == CUBE_A), dest, s.a)
    b = np.where(placing & (s.held == CUBE_B), dest, s.b)
    held = np.where(placing, NONE, held)
    return BatchState(g, a, b, s.temp, s.a0, s.b0, held), event


def disturb(
    s: BatchState, disturb_p: float, u_disturb: np.ndarray, u_cube: np.ndarray, u_dest: np.ndarray
) -> tuple[BatchState, np.ndarray]:
    """`world.disturb` for every row, given its three uniform draws; returns (state, moved [N])."""
    n, g = len(s), s.grid_size
    moved = u_disturb < disturb_p if disturb_p > 0.0 else np.zeros(n, dtype=bool)
    if not moved.any():
        return s, moved
    # Resting cubes in the order (A, B); with both resting, u_cube picks one of the two.
    move_a = np.where(s.held == NONE, u_cube < 0.5, s.held == CUBE_B)
    blocked = np.zeros((n, g * g), dtype=bool)
    rows = np.arange(n)
    for cell in (s.a0, s.b0, s.temp, s.a, s.b):
        blocked[rows, cell] = True
    _, dest = _pick_kth(~blocked, u_dest)
    a = np.where(moved & move_a, dest, s.a)
    b = np.where(moved & ~move_a, dest, s.b)
    return BatchState(g, a, b, s.temp, s.a0, s.b0, s.held), moved
