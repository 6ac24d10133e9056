"""A classical-planning baseline: the swap task in PDDL, solved by pyperplan and replanned FF-Replan style.

The planner sees the same observation dict as the learned planner and answers with the same `Decision`.
It keeps the current plan and the observation it expects after each action; whenever the world disagrees
(a pick slipped, a place landed on a neighbouring cell, a person moved a cube) it throws the rest of the plan
away and plans again from what it observes. That is FF-Replan (Yoon, Fern & Givan, 2007): a deterministic
domain model, and replanning as the only answer to outcomes the model does not predict.

The domain is parsed once from `DOMAIN_PDDL` with unified-planning's `PDDLReader`; each (re)planning call
clones it and adds only the cells that matter (where A and B are now, their start cells, TEMP: 3 to 5
objects), which keeps grounding and search in the low milliseconds. `problem_pddl` renders such a problem
back to PDDL text for inspection.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import up_pyperplan.engine as up_pyperplan_engine
from unified_planning.engines import PlanGenerationResultStatus
from unified_planning.io import PDDLReader, PDDLWriter
from unified_planning.model import Problem
from unified_planning.shortcuts import OneshotPlanner, get_environment

from src.task.decision import Decision

Cell = tuple[int, int]

# The swap task. A held cube is at no cell, so picking frees its cell; `free` is kept explicitly because
# STRIPS has no negative preconditions here and a place must not stack cubes.
DOMAIN_PDDL = """\
(define (domain swap-cubes)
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

# Successful plans come back with one of these statuses; anything else means no plan.
_SOLVED = (PlanGenerationResultStatus.SOLVED_SATISFICING, PlanGenerationResultStatus.SOLVED_OPTIMALLY)

# Cube object names in the PDDL problem, and the pick decision for each.
_CUBES = ("a", "b")
_PICK = {"a": "PickA", "b": "PickB"}


@dataclass(frozen=True)
class _State:
    """What the planner believes about the world: resting cells of A and B, and which cube is held.

    A held cube keeps the cell it last rested on, as in the observation, so a state can be compared
    to an observation field by field.
    """

    a: Cell
    b: Cell
    held: str | None = None

    def cell(self, cube: str) -> Cell:
        return self.a if cube == "a" else self.b


def _cell_name(cell: Cell) -> str:
    return f"c{cell[0]}_{cell[1]}"


def _as_cell(value: Any) -> Cell:
    # Observations may carry numpy integers or lists; compare plain int tuples.
    x, y = value
    return int(x), int(y)


class _DropPyperplanInfo(logging.Filter):
    """pyperplan logs a dozen INFO lines per search through the root logger; over thousands of
    episodes that floods evaluate.log and costs more time than the search itself."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno > logging.INFO or "pyperplan" not in record.pathname


_PYPERPLAN_FILTER = _DropPyperplanInfo()


def _quiet_pyperplan() -> None:
    """Install the filter on the root logger once, when a replanner is built (not at import)."""
    root = logging.getLogger()
    if _PYPERPLAN_FILTER not in root.filters:
        root.addFilter(_PYPERPLAN_FILTER)


def _sorted_grounding() -> None:
    """Make pyperplan's grounded operator list sorted by name, once, when a replanner is built.

    pyperplan grounds through sets of object names, so its operator order, and with it which of two
    equally short plans a search returns (PickA or PickB first), follows Python's per-process string
    hashing (PYTHONHASHSEED). With the operators sorted, breadth-first search returns the same plan in
    every process; the heuristic searches stay hash-dependent (their relaxed-plan ties come from sets).
    """
    if getattr(up_pyperplan_engine._ground, "_sorted", False):
        return
    ground = up_pyperplan_engine._ground

    def sorted_ground(*args, **kwargs):
        task = ground(*args, **kwargs)
        task.operators.sort(key=lambda op: op.name)
        return task

    sorted_ground._sorted = True
    up_pyperplan_engine._ground = sorted_ground


def _suppress_credits() -> None:
    # unified-planning prints an engine credits banner to stdout on every engine creation.
    get_environment().credits_stream = None


def parse_domain() -> Problem:
    """The swap domain as a unified-planning problem with no objects, init or goal."""
    _suppress_credits()
    return PDDLReader().parse_problem_string(DOMAIN_PDDL)


def build_problem(domain: Problem, state: _State, a0: Cell, b0: Cell, temp: Cell) -> Problem:
    """The swap problem from `state`: objects are only the cells of A, B, their starts and TEMP."""
    problem = domain.clone()
    problem.name = "swap"
    cube_t, cell_t = problem.user_type("cube"), problem.user_type("cell")
    at, holding = problem.fluent("at"), problem.fluent("holding")
    handempty, free = problem.fluent("handempty"), problem.fluent("free")

    cubes = {name: problem.add_object(name, cube_t) for name in _CUBES}
    # dict.fromkeys dedups while keeping a stable order, so the same state always yields the same problem.
    cells = {c: problem.add_object(_cell_name(c), cell_t) for c in dict.fromkeys((state.a, state.b, a0, b0, temp))}

    occupied = set()
    for name in _CUBES:
        if state.held == name:
            problem.set_initial_value(holding(cubes[name]), True)
        else:
            occupied.add(state.cell(name))
            problem.set_initial_value(at(cubes[name], cells[state.cell(name)]), True)
    problem.set_initial_value(handempty, state.held is None)
    for cell, obj in cells.items():
        problem.set_initial_value(free(obj), cell not in occupied)

    problem.add_goal(at(cubes["a"], cells[b0]))
    problem.add_goal(at(cubes["b"], cells[a0]))
    problem.add_goal(handempty)
    return problem


def problem_pddl(problem: Problem) -> str:
    """The PDDL text of a problem built by `build_problem` (for logs and reports)."""
    return PDDLWriter(problem).get_problem()


class PDDLReplanner:
    """FF-Replan over the swap domain, with the learned planner's `reset()` / `act(obs)` contract.

    ``search`` and ``heuristic`` are pyperplan's. The default is breadth-first search: complete, shortest
    plans, and on this domain's five-cell abstraction as fast as FF's enforced hill-climbing on h_FF
    (``search="ehs", heuristic="hff"``), which is also offered. Only breadth-first search is reproducible
    across processes (see `_sorted_grounding`), so a seeded evaluation gives the same metrics every time.
    When ``search`` finds nothing (enforced hill-climbing is incomplete) the planner falls back to
    ``fallback_search`` (complete) with the same heuristic, as FF falls back to best-first search.

    Attributes:
        n_replans: plans made because an observation differed from the prediction (the first plan of an
            episode is not a replan).
        n_plans: all planner calls, first plans included.

    Replan latency is measured where every policy's is, per decision (``latency_p99_us`` in the summary).
    """

    def __init__(self, search: str = "bfs", heuristic: str = "hff", fallback_search: str = "wastar") -> None:
        _quiet_pyperplan()
        _sorted_grounding()
        self._domain = parse_domain()
        self._planner = OneshotPlanner(name="pyperplan", params={"search": search, "heuristic": heuristic})
        self._fallback = OneshotPlanner(name="pyperplan", params={"search": fallback_search, "heuristic": heuristic})
        self.n_replans = 0
        self.n_plans = 0
        self.reset()

    def reset(self) -> None:
        """Start a new episode: forget the start cells, the plan and the held cube. Counters keep running."""
        self._a0: Cell | None = None
        self._b0: Cell | None = None
        self._plan: list[tuple[str, str, Cell]] = []
        self._expected: _State | None = None
        self._held: str | None = None
        self._last_pick: str | None = None

    def close(self) -> None:
        """Release the planning engines."""
        self._planner.destroy()
        self._fallback.destroy()

    def __enter__(self) -> PDDLReplanner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def act(self, obs: dict) -> Decision:
        """The next decision for ``obs`` = {cube_a, cube_b, gripper_full, temp}."""
        a, b, temp = _as_cell(obs["cube_a"]), _as_cell(obs["cube_b"]), _as_cell(obs["temp"])
        full = bool(obs["gripper_full"])
        if self._a0 is None:
            self._a0, self._b0 = a, b

        # The observation only says the gripper is full; which cube is in it is the one we last asked
        # to pick (a pick that slipped leaves the gripper empty, so a full gripper means it succeeded).
        if not full:
            self._held = None
        elif self._held is None:
            if self._last_pick is None:
                raise ValueError("gripper is full but this planner never picked a cube: cannot tell which is held")
            self._held = self._last_pick
        observed = _State(a, b, self._held)

        if self._expected is None:
            self._make_plan(observed, temp)
        elif observed != self._expected:
            self.n_replans += 1
            self._make_plan(observed, temp)

        if not self._plan:
            self._expected = observed
            self._last_pick = None
            return Decision("End")
        kind, cube, cell = self._plan.pop(0)
        if kind == "pick":
            self._expected = _State(observed.a, observed.b, cube)
            self._last_pick = cube
            return Decision(_PICK[cube])
        self._expected = _State(cell if cube == "a" else observed.a, cell if cube == "b" else observed.b, None)
        self._last_pick = None
        return Decision("Place", cell[0], cell[1])

    def _make_plan(self, state: _State, temp: Cell) -> None:
        problem = build_problem(self._domain, state, self._a0, self._b0, temp)
        result = self._planner.solve(problem)
        if result.status not in _SOLVED:
            result = self._fallback.solve(problem)
        self.n_plans += 1
        if result.status not in _SOLVED:
            raise RuntimeError(f"pyperplan found no plan ({result.status.name}) for:\n{problem_pddl(problem)}")
        cells = {_cell_name(c): c for c in (state.a, state.b, self._a0, self._b0, temp)}
        self._plan = [
            (ai.action.name, ai.actual_parameters[0].object().name, cells[ai.actual_parameters[1].object().name])
            for ai in result.plan.actions
        ]
