"""A classical-planning baseline: the task in PDDL, solved by Fast Downward, replanned FF-Replan style.

The planner sees the same observation dict as the learned planner and answers with the same `Decision`, for the
swap and for N cubes (`TaskSpec`). It keeps the current plan and the observation it expects after each action;
whenever the world disagrees (a pick slipped, a place landed elsewhere, a person moved a cube) it throws the rest of
the plan away and plans again from what it observes. That is FF-Replan (Yoon, Fern & Givan, 2007): a deterministic
domain model, and replanning as the only answer to outcomes the model does not predict. With ``replan=False`` it is
the open-loop plan: one plan made at the start and followed blind, the floor that shows what replanning buys.

The search is Fast Downward's greedy best-first search on the FF heuristic with preferred operators
(`SEARCH_CONFIG`): breadth-first search, which the two-cube swap could afford, does not reach six cubes. Fast
Downward is a program of its own (its driver ships in the ``up-fast-downward`` package), deterministic for a given
problem, so every process makes the same plans; each call runs it in a directory of its own, so that planners in
several processes never share its intermediate files. The domain is parsed once from `DOMAIN_PDDL` with
unified-planning's `PDDLReader`; each (re)planning call clones it and adds only the cells that matter (where the
cubes are now, their goals, the TEMP cells); `PDDLWriter` writes what Fast Downward reads, and `problem_pddl` renders
a problem for inspection.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from unified_planning.io import PDDLReader, PDDLWriter
from unified_planning.model import Problem
from unified_planning.shortcuts import get_environment

from src.task.decision import Decision
from src.task.spec import TaskSpec

Cell = tuple[int, int]

# A held cube is at no cell, so picking frees its cell; `free` is kept explicitly because STRIPS has no negative
# preconditions here and a place must not stack cubes.
DOMAIN_PDDL = """\
(define (domain cubes)
  (:requirements :strips :typing)
  (:types cube cell)
  (:predicates
    (at ?c - cube ?p - cell)
    (holding ?c - cube)
    (handempty)
    (free ?p - cell))
  (:action pick
    :parameters (?c - cube ?p - cell)
    :precondition (and (at ?c ?p) (handempty))
    :effect (and (holding ?c) (free ?p) (not (at ?c ?p)) (not (handempty))))
  (:action place
    :parameters (?c - cube ?p - cell)
    :precondition (and (holding ?c) (free ?p))
    :effect (and (at ?c ?p) (handempty) (not (free ?p)) (not (holding ?c)))))
"""
# Fast Downward's lazy greedy best-first search on h_FF with its preferred operators: FF's own recipe, without the
# enforced hill-climbing that can fail.
SEARCH_CONFIG = "let(hff,ff(),lazy_greedy([hff],preferred=[hff]))"
# How long one plan may take (s): a state of six cubes plans in about 0.1 s, almost all of it the program's start.
PLAN_TIMEOUT_S = 60

# The swap's names of its two cubes' picks.
_SWAP_PICKS = ("PickA", "PickB")


@dataclass(frozen=True)
class _State:
    """What the planner believes about the world: each cube's resting cell, and which cube is held.

    A held cube keeps the cell it last rested on, as in the observation, so a state can be compared
    to an observation field by field.
    """

    cubes: tuple[Cell, ...]
    held: int | None = None


def _cell_name(cell: Cell) -> str:
    return f"c{cell[0]}_{cell[1]}"


def _as_cell(value: Any) -> Cell:
    # Observations may carry numpy integers or lists; compare plain int tuples.
    x, y = value
    return int(x), int(y)


def _suppress_credits() -> None:
    # unified-planning prints an engine credits banner to stdout on every engine creation.
    get_environment().credits_stream = None


@cache
def fast_downward() -> Path:
    """Fast Downward's driver script, as the ``up-fast-downward`` package ships it (found, not imported)."""
    spec = importlib.util.find_spec("up_fast_downward")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("the PDDL baselines need Fast Downward: pip install up-fast-downward (in requirements.lock)")
    return Path(spec.submodule_search_locations[0]) / "downward" / "fast-downward.py"


def solve(problem: Problem, search_config: str = SEARCH_CONFIG) -> list[tuple[str, str, str]]:
    """Fast Downward's plan for ``problem``: (action, cube, cell) names in order; a RuntimeError naming the
    problem when it finds none."""
    writer = PDDLWriter(problem)
    with tempfile.TemporaryDirectory(prefix="fast-downward-") as tmp:
        domain, task, plan = Path(tmp, "domain.pddl"), Path(tmp, "problem.pddl"), Path(tmp, "plan")
        domain.write_text(writer.get_domain())
        task.write_text(writer.get_problem())
        cmd = [sys.executable, str(fast_downward()), "--sas-file", str(Path(tmp, "output.sas")), "--plan-file",
               str(plan), str(domain), str(task), "--search", search_config]  # fmt: skip
        done = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, timeout=PLAN_TIMEOUT_S)
        if done.returncode != 0 or not plan.is_file():
            raise RuntimeError(
                f"Fast Downward found no plan (exit status {done.returncode}) for:\n{writer.get_problem()}"
            )
        steps = [line.strip("()\n").split() for line in plan.read_text().splitlines() if line.startswith("(")]
    return [(step[0], step[1], step[2]) for step in steps]


def parse_domain() -> Problem:
    """The cubes domain as a unified-planning problem with no objects, init or goal."""
    _suppress_credits()
    return PDDLReader().parse_problem_string(DOMAIN_PDDL)


def build_problem(domain: Problem, state: _State, goals: tuple[Cell, ...], temps: tuple[Cell, ...]) -> Problem:
    """The problem from ``state``: every cube on its goal, the hand empty; the objects are the cubes and only the
    cells that matter (the cubes' cells, their goals, the TEMP cells)."""
    problem = domain.clone()
    problem.name = "cubes"
    cube_t, cell_t = problem.user_type("cube"), problem.user_type("cell")
    at, holding = problem.fluent("at"), problem.fluent("holding")
    handempty, free = problem.fluent("handempty"), problem.fluent("free")

    cubes = [problem.add_object(f"k{i}", cube_t) for i in range(len(state.cubes))]
    # dict.fromkeys dedups while keeping a stable order, so the same state always yields the same problem.
    cells = {c: problem.add_object(_cell_name(c), cell_t) for c in dict.fromkeys((*state.cubes, *goals, *temps))}
    occupied = set()
    for i, cell in enumerate(state.cubes):
        if state.held == i:
            problem.set_initial_value(holding(cubes[i]), True)
        else:
            occupied.add(cell)
            problem.set_initial_value(at(cubes[i], cells[cell]), True)
    problem.set_initial_value(handempty, state.held is None)
    for cell, obj in cells.items():
        problem.set_initial_value(free(obj), cell not in occupied)
    for i, goal in enumerate(goals):
        problem.add_goal(at(cubes[i], cells[goal]))
    problem.add_goal(handempty)
    return problem


def problem_pddl(problem: Problem) -> str:
    """The PDDL text of a problem built by `build_problem` (for logs and reports)."""
    return PDDLWriter(problem).get_problem()


class PDDLReplanner:
    """FF-Replan over the cubes domain (or, ``replan=False``, the open-loop plan), with the learned planner's
    `reset()` / `act(obs)` contract, for ``task`` (None: the swap).

    Attributes:
        n_replans: plans made because an observation differed from the prediction (the first plan of an
            episode is not a replan).
        n_plans: all planner calls, first plans included.

    Replan latency is measured where every policy's is, per decision (``latency_p99_us`` in the summary).
    """

    def __init__(self, task: TaskSpec | None = None, replan: bool = True, search_config: str = SEARCH_CONFIG):
        self.task = task or TaskSpec()
        self.replan = replan
        self.search_config = search_config
        self._domain = parse_domain()
        self.n_replans = 0
        self.n_plans = 0
        self.reset()

    def reset(self) -> None:
        """Start a new episode: forget the goals, the plan and the held cube. Counters keep running."""
        self._goals: tuple[Cell, ...] | None = None
        self._temps: tuple[Cell, ...] = ()
        self._plan: list[tuple[str, int, Cell]] = []
        self._expected: _State | None = None
        self._held: int | None = None
        self._last_pick: int | None = None

    def close(self) -> None:
        """Nothing to release: each plan is a Fast Downward run of its own."""

    def __enter__(self) -> PDDLReplanner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _observed(self, obs: dict) -> _State:
        """The observation as a state (and, at an episode's first, its goals and TEMP cells)."""
        if not self.task.is_swap:
            cubes = tuple(_as_cell(c) for c in obs["cubes"])
            if self._goals is None:
                self._goals = tuple(_as_cell(c) for c in obs["goals"])
                self._temps = tuple(_as_cell(c) for c in obs["temps"])
            return _State(cubes, None if obs["held"] is None else int(obs["held"]))
        a, b = _as_cell(obs["cube_a"]), _as_cell(obs["cube_b"])
        if self._goals is None:
            self._goals, self._temps = (b, a), (_as_cell(obs["temp"]),)
        # The swap's observation only says the gripper is full; which cube is in it is the one we last asked
        # to pick (a pick that slipped leaves the gripper empty, so a full gripper means it succeeded).
        if not obs["gripper_full"]:
            self._held = None
        elif self._held is None:
            if self._last_pick is None:
                raise ValueError("gripper is full but this planner never picked a cube: cannot tell which is held")
            self._held = self._last_pick
        return _State((a, b), self._held)

    def act(self, obs: dict) -> Decision:
        """The next decision for an observation (the swap's dict, or the N-cube one)."""
        observed = self._observed(obs)
        if self._expected is None:
            self._make_plan(observed)
        elif observed != self._expected and self.replan:
            self.n_replans += 1
            self._make_plan(observed)

        if not self._plan:
            self._expected = observed
            self._last_pick = None
            return Decision("End")
        kind, cube, cell = self._plan.pop(0)
        if kind == "pick":
            self._expected = _State(observed.cubes, cube)
            self._last_pick = cube
            return Decision(_SWAP_PICKS[cube]) if self.task.is_swap else Decision("Pick", cube=cube)
        cubes = list(observed.cubes)
        cubes[cube] = cell
        self._expected = _State(tuple(cubes), None)
        self._last_pick = None
        return Decision("Place", cell[0], cell[1])

    def _make_plan(self, state: _State) -> None:
        problem = build_problem(self._domain, state, self._goals, self._temps)
        steps = solve(problem, self.search_config)
        self.n_plans += 1
        cells = {_cell_name(c): c for c in (*state.cubes, *self._goals, *self._temps)}
        self._plan = [(kind, int(cube.removeprefix("k")), cells[cell]) for kind, cube, cell in steps]
