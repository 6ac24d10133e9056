"""The task as data: how many cubes, where each must go, and how many free cells may serve as TEMP.

    TaskSpec()                                          # task=swap: the paper's two cubes, swapped, one TEMP
    TaskSpec("permute", n_cubes=(2, 3, 4), goals="derangement", n_temps=1)

Each cube ``i`` has a start cell and a goal cell, and the goals are a permutation of the start cells: cube ``i``'s
goal is the start of cube ``perm[i]``. ``goals`` says how the permutation is drawn per episode: ``derangement``
(every cube moves), ``any`` (fixed points allowed), or a tuple of cycle types, each a tuple of cycle lengths, e.g.
``((2,), (3,))`` (one transposition, or one 3-cycle; the other cubes stay home). ``swap`` is the paper's: two cubes
that trade places. ``n_cubes`` lists the cube counts an episode draws from, uniformly.

Every layer reads the task from here: the world and the batched world, the expert, the generator and its cache
key, the encodings, the planner's observation, the PDDL replanner, the envs and the evaluation's summary.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

TASKS = ("swap", "permute")
MIN_CUBES, MAX_CUBES = 2, 6
GOAL_FAMILIES = ("derangement", "any")
SWAP_GOALS = "swap"
# The swap's observation (the paper's seven values): cube A's cell, cube B's cell, the gripper bit, TEMP's cell.
SWAP_FIELDS = ("ax", "ay", "bx", "by", "gripper_full", "tx", "ty")


class TaskError(ValueError):
    """A task that cannot be set up as asked; the message is one line naming the setting and what is allowed."""


@dataclass(frozen=True)
class TaskSpec:
    """One task: ``name`` (swap or permute), the cube counts, the goal family and the number of TEMP cells."""

    name: str = "swap"
    n_cubes: tuple[int, ...] = (2,)
    goals: str | tuple[tuple[int, ...], ...] = SWAP_GOALS
    n_temps: int = 1

    @classmethod
    def swap(cls) -> TaskSpec:
        return cls()

    @classmethod
    def from_settings(cls, settings: dict | None) -> TaskSpec:
        """The spec a config node or a checkpoint's record (`settings`) describes; None or {} is the swap."""
        if not settings:
            return cls()
        name = settings.get("name", "swap")
        if name == "swap":
            return cls()
        n = settings.get("n_cubes", 2)
        counts = tuple(int(v) for v in n) if isinstance(n, Sequence) and not isinstance(n, str) else (n,)
        goals = settings.get("goals", "derangement")
        if not isinstance(goals, str):
            goals = tuple(tuple(int(c) for c in cycle_type) for cycle_type in goals)
        return cls(name, counts, goals, settings.get("n_temps", 1))

    @property
    def is_swap(self) -> bool:
        return self.name == "swap"

    @property
    def n_max(self) -> int:
        """The most cubes an episode of this task has: the observation's cube slots."""
        return max(self.n_cubes)

    def settings(self) -> dict:
        """What a cache key, a checkpoint and a summary record of the task: {} for the swap, so that what they
        recorded before tasks existed stays as it was."""
        if self.is_swap:
            return {}
        goals = self.goals if isinstance(self.goals, str) else [list(t) for t in self.goals]
        return {"name": self.name, "n_cubes": list(self.n_cubes), "goals": goals, "n_temps": self.n_temps}

    def goals_label(self) -> str:
        """The goal family as a summary and a table name it: swap, derangement, any, or e.g. ``2|3`` for
        ``((2,), (3,))`` and ``2+2`` for ``((2, 2),)``."""
        if isinstance(self.goals, str):
            return self.goals
        return "|".join("+".join(str(c) for c in t) for t in self.goals)

    def with_cubes(self, n_cubes: int | Sequence[int]) -> TaskSpec:
        counts = (n_cubes,) if isinstance(n_cubes, int) else tuple(n_cubes)
        return TaskSpec(self.name, counts, self.goals, self.n_temps)

    # ---- checks ---------------------------------------------------------------------------------------------

    def check(self, grid_size: int, prefix: str = "task") -> None:
        """Raise `TaskError` for the first setting that cannot be used on a ``grid_size`` grid."""
        if self.name not in TASKS:
            raise TaskError(f"{prefix}.name={self.name!r} is not allowed; choose one of {list(TASKS)}")
        if self.is_swap:
            return
        counts = self.n_cubes
        if not counts or any(isinstance(n, bool) or not isinstance(n, int | np.integer) for n in counts):
            raise TaskError(f"{prefix}.n_cubes={list(counts)!r} is not allowed; give an integer or a list of integers")
        bad = [n for n in counts if not MIN_CUBES <= n <= MAX_CUBES]
        if bad:
            raise TaskError(f"{prefix}.n_cubes={bad[0]} is not allowed; a task has {MIN_CUBES} to {MAX_CUBES} cubes")
        if isinstance(self.n_temps, bool) or not isinstance(self.n_temps, int | np.integer) or self.n_temps < 1:
            raise TaskError(f"{prefix}.n_temps={self.n_temps!r} is not allowed; it must be an integer >= 1")
        cells = grid_size * grid_size
        if self.n_max + self.n_temps + 1 > cells:
            raise TaskError(
                f"{prefix}.n_cubes={self.n_max} with {prefix}.n_temps={self.n_temps} needs more cells than the "
                f"{grid_size}x{grid_size} grid has free: the cubes, the TEMP cells and one free cell must fit in "
                f"{cells}"
            )
        if isinstance(self.goals, str):
            if self.goals not in GOAL_FAMILIES:
                raise TaskError(
                    f"{prefix}.goals={self.goals!r} is not allowed; choose one of {list(GOAL_FAMILIES)} or a list "
                    "of cycle types such as [[2],[3]]"
                )
            return
        if not self.goals:
            raise TaskError(f"{prefix}.goals=[] is not allowed; give at least one cycle type, such as [[2],[3]]")
        for cycle_type in self.goals:
            if not cycle_type or any(c < 2 for c in cycle_type):
                raise TaskError(
                    f"{prefix}.goals has the cycle type {list(cycle_type)}; a cycle type lists cycle lengths of "
                    "at least 2, such as [2], [3] or [2,2]"
                )
        for n in counts:
            if not [t for t in self.goals if sum(t) <= n]:
                raise TaskError(
                    f"{prefix}.goals={[list(t) for t in self.goals]} has no cycle type that {n} cubes can make "
                    f"(task.n_cubes={n}); give a cycle type of at most {n} cubes"
                )

    # ---- drawing an episode's permutation ---------------------------------------------------------------------

    def draw_permutation(self, n: int, rng: np.random.Generator) -> tuple[int, ...]:
        """The goal permutation of one episode of ``n`` cubes: cube ``i``'s goal is cube ``perm[i]``'s start."""
        if self.is_swap:
            return (1, 0)
        if self.goals == "any":
            return tuple(int(i) for i in rng.permutation(n))
        if self.goals == "derangement":
            while True:
                perm = rng.permutation(n)
                if not np.any(perm == np.arange(n)):
                    return tuple(int(i) for i in perm)
        fitting = [t for t in self.goals if sum(t) <= n]
        cycle_type = fitting[int(rng.integers(len(fitting)))]
        return permutation_of_type(cycle_type, rng.permutation(n))


def permutation_of_type(cycle_type: Sequence[int], order: Sequence[int]) -> tuple[int, ...]:
    """The permutation whose cycles take ``order``'s entries in turn, one cycle per length of ``cycle_type``; the
    entries left over are fixed points. With ``order`` a uniformly random permutation, every permutation of that
    cycle type is equally likely."""
    perm = list(range(len(order)))
    at = 0
    for length in cycle_type:
        cycle = [int(c) for c in order[at : at + length]]
        for j, cube in enumerate(cycle):
            perm[cube] = cycle[(j + 1) % length]
        at += length
    return tuple(perm)


def cycle_type(perm: Sequence[int]) -> tuple[int, ...]:
    """The lengths of ``perm``'s cycles of two or more cubes, longest first (fixed points left out)."""
    seen, lengths = set(), []
    for start in range(len(perm)):
        if start in seen:
            continue
        length, i = 0, start
        while i not in seen:
            seen.add(i)
            i = int(perm[i])
            length += 1
        if length > 1:
            lengths.append(length)
    return tuple(sorted(lengths, reverse=True))


def min_moves(perm: Sequence[int]) -> int:
    """The fewest pick-and-place moves that put every cube on its goal with one TEMP: a cycle of k cubes takes
    k + 1 (one cube parked on TEMP, the others moved along the chain, the parked one last); fixed points none."""
    return sum(k + 1 for k in cycle_type(perm))


def as_spec(task: Any) -> TaskSpec:
    """A `TaskSpec` from a spec, a dict or a Hydra config node (None: the swap)."""
    if isinstance(task, TaskSpec):
        return task
    if task is None:
        return TaskSpec()
    if hasattr(task, "items"):
        from omegaconf import DictConfig, OmegaConf

        settings = OmegaConf.to_container(task, resolve=True) if isinstance(task, DictConfig) else dict(task)
        return TaskSpec.from_settings(settings)
    raise TypeError(f"a task is a TaskSpec, a dict or a config node, got {type(task).__name__}")


@dataclass(frozen=True)
class ObsLayout:
    """The columns of one observation row in arrays (a dataset's ``obs``, the batched world's): integers.

    The swap: `SWAP_FIELDS`. A permute task with ``slots`` cube slots and ``n_temps`` TEMP cells: each slot's
    cell (``x<i>``, ``y<i>``), the held cube's slot (``held``, -1 for none), each TEMP's cell (``tx<j>``, ``ty<j>``)
    and each slot's goal cell (``gx<i>``, ``gy<i>``); a slot without a cube has -1 in its four cells.
    """

    slots: int
    n_temps: int
    swap: bool = False

    @property
    def fields(self) -> tuple[str, ...]:
        if self.swap:
            return SWAP_FIELDS
        cubes = [f"{c}{i}" for i in range(self.slots) for c in ("x", "y")]
        temps = [f"t{c}{j}" for j in range(self.n_temps) for c in ("x", "y")]
        goals = [f"g{c}{i}" for i in range(self.slots) for c in ("x", "y")]
        return (*cubes, "held", *temps, *goals)

    @property
    def width(self) -> int:
        return len(self.fields)

    @property
    def pad_value(self) -> int:
        """What a dataset's rows hold past an episode's end: the swap's zeros, as they always were; a permute
        task's -1, a step with no cube (which the set network skips)."""
        return 0 if self.swap else -1

    @property
    def held_column(self) -> int:
        """The swap's gripper bit, a permute task's held slot."""
        return 4 if self.swap else 2 * self.slots

    def temp_column(self, j: int) -> int:
        return 5 if self.swap else 2 * self.slots + 1 + 2 * j

    def goal_column(self, i: int) -> int:
        if self.swap:
            raise ValueError("the swap's observation has no goal columns: its goals are the other cube's start")
        return 2 * self.slots + 1 + 2 * self.n_temps + 2 * i

    def cell_columns(self) -> list[int]:
        """Every column that holds a cell coordinate (cubes, TEMP cells, goals)."""
        return [i for i, f in enumerate(self.fields) if f not in ("held", "gripper_full")]

    def widen(self, rows: np.ndarray, slots: int) -> np.ndarray:
        """Rows [..., width] of this permute layout in a layout of ``slots`` >= its slots: the new slots empty."""
        if slots == self.slots:
            return rows
        if self.swap or slots < self.slots:
            raise ValueError(f"a layout of {self.slots} cube slots cannot be widened to {slots}")
        extra = slots - self.slots
        pad = np.full((*rows.shape[:-1], 2 * extra), -1, dtype=rows.dtype)
        held_at, goals_at = self.held_column, self.goal_column(0)
        return np.concatenate([rows[..., :held_at], pad, rows[..., held_at:goals_at], rows[..., goals_at:], pad], -1)

    @classmethod
    def of_width(cls, width: int, n_temps: int) -> ObsLayout:
        """The permute layout whose rows have ``width`` columns (the number of slots follows)."""
        slots, rest = divmod(width - 1 - 2 * n_temps, 4)
        if rest or slots < 1:
            raise ValueError(f"an observation row of {width} columns is no permute layout with {n_temps} TEMP cells")
        return cls(slots, n_temps)


def layout_of(spec: TaskSpec, slots: int | None = None) -> ObsLayout:
    """The observation layout of ``spec`` (``slots``: a permute layout with that many cube slots, default the
    task's most cubes)."""
    if spec.is_swap:
        return ObsLayout(2, 1, swap=True)
    return ObsLayout(slots or spec.n_max, spec.n_temps)
