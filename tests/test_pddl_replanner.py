"""The PDDL FF-Replan baseline (Fast Downward) solves the symbolic world in closed loop, the swap and N cubes, and
replans on failures; the open-loop plan does not."""

import numpy as np
import pytest

from src.policies.pddl import PDDLReplanner, build_problem, parse_domain, problem_pddl
from src.task import world
from src.task.events import Event
from src.task.spec import TaskSpec
from tests.helpers import obs_of, run_episode, to_world

GRID = 10
MAX_STEPS = 100
SEEDS = range(6)
NO_FAILURES = world.FailureModel(0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def planner():
    with PDDLReplanner() as p:
        yield p


@pytest.mark.slow  # Fast Downward runs, one a decision that left the plan
@pytest.mark.parametrize("disturb_p", [0.0, 0.1])
def test_solves_seeded_episodes_with_failures(planner, disturb_p):
    failures = world.FailureModel(0.2, 0.2, 0.0)
    total_surprises = total_disturbances = 0
    for seed in SEEDS:
        rng = np.random.default_rng(seed)
        state = world.sample_initial_state(TaskSpec(), GRID, rng)
        replans_before = planner.n_replans
        final, ended, surprises, disturbances = run_episode(planner, state, rng, failures, disturb_p)
        assert ended, f"seed {seed}: no End within {MAX_STEPS} steps"
        assert final.is_solved(), f"seed {seed}: said End in {final}"
        # Every failure or disturbance changes the next observation (a slip leaves the gripper empty,
        # a misplace or a disturbance moves a cube to another cell), and nothing else does: FF-Replan
        # must replan exactly once per such step.
        assert planner.n_replans - replans_before == surprises, f"seed {seed}"
        total_surprises += surprises
        total_disturbances += disturbances
    # The seeds must actually exercise recovery, or this test would only cover the nominal plan.
    assert total_surprises > 0
    assert (total_disturbances > 0) == (disturb_p > 0)


def test_nominal_episode_is_six_actions_and_end(planner):
    rng = np.random.default_rng(123)
    state = world.sample_initial_state(TaskSpec(), GRID, rng)
    planner.reset()
    replans_before = planner.n_replans
    decisions = []
    for _ in range(MAX_STEPS):
        decision = planner.act(obs_of(state))
        decisions.append(decision)
        action, cell = to_world(decision)
        if action == world.END:
            break
        state, event = world.apply_action(state, action, cell, rng, NO_FAILURES)
        assert event == Event.OK
    assert len(decisions) == world.MIN_EPISODE_LEN
    assert state.is_solved()
    assert planner.n_replans == replans_before
    # Both cubes end on the other's start cell, so the last place targets one of them.
    assert (decisions[-2].x, decisions[-2].y) in {state.a0, state.b0}


def test_replans_after_pick_slip(planner):
    state = world.WorldState.swap(GRID, (1, 1), (8, 8), (5, 5), (1, 1), (8, 8))
    rng = np.random.default_rng(0)
    planner.reset()
    before = planner.n_replans
    first = planner.act(obs_of(state))
    assert first.action in ("PickA", "PickB")
    state, event = world.apply_action(state, *to_world(first), rng, world.FailureModel(1.0, 0.0, 0.0))
    assert event == Event.PICK_SLIP
    retry = planner.act(obs_of(state))
    assert planner.n_replans == before + 1
    assert retry == first  # from the same state, the same pick is the way on


def test_replans_after_misplace_and_tracks_the_held_cube(planner):
    state = world.WorldState.swap(GRID, (1, 1), (8, 8), (5, 5), (1, 1), (8, 8))
    rng = np.random.default_rng(0)
    planner.reset()
    before = planner.n_replans
    pick = planner.act(obs_of(state))
    state, _ = world.apply_action(state, *to_world(pick), rng, NO_FAILURES)
    place = planner.act(obs_of(state))
    assert place.action == "Place" and (place.x, place.y) == state.temp
    state, event = world.apply_action(state, *to_world(place), rng, world.FailureModel(0.0, 1.0, 0.0))
    assert event == Event.MISPLACE
    decisions = []
    for _ in range(MAX_STEPS):
        decisions.append(planner.act(obs_of(state)))
        action, cell = to_world(decisions[-1])
        if action == world.END:
            break
        state, event = world.apply_action(state, action, cell, rng, NO_FAILURES)
        assert event == Event.OK
    assert state.is_solved()
    # One replan for the misplace, then none: the gripper only says "full", so had the planner believed
    # it held the other cube, its model would have moved the wrong cube on Place and the world would
    # have disagreed.
    assert planner.n_replans == before + 1
    # The misplaced cube left its start cell free, so the shortest way on is the other cube to that cell
    # and the misplaced one to its goal: four actions and End, not "pick the misplaced cube again".
    other = "PickB" if pick.action == "PickA" else "PickA"
    assert [d.action for d in decisions] == [other, "Place", pick.action, "Place", "End"]


def test_replans_when_a_person_moves_a_cube(planner):
    state = world.WorldState.swap(GRID, (1, 1), (8, 8), (5, 5), (1, 1), (8, 8))
    rng = np.random.default_rng(0)
    planner.reset()
    before = planner.n_replans
    for _ in range(4):  # A to TEMP, B to A's start (or the mirror plan)
        state, event = world.apply_action(state, *to_world(planner.act(obs_of(state))), rng, NO_FAILURES)
        assert event == Event.OK
    moved = state.moved(0, (0, 9)) if state.a != state.b0 else state.moved(1, (0, 9))
    decision = planner.act(obs_of(moved))
    assert planner.n_replans == before + 1
    assert decision.action == ("PickA" if moved.a == (0, 9) else "PickB")


def test_full_gripper_without_own_pick_is_rejected(planner):
    planner.reset()
    with pytest.raises(ValueError, match="never picked"):
        planner.act({"cube_a": (1, 1), "cube_b": (2, 2), "gripper_full": True, "temp": (3, 3)})


def test_problem_has_only_the_cells_that_matter():
    from src.policies.pddl import _State

    domain = parse_domain()
    nominal = build_problem(domain, _State(((1, 1), (8, 8))), ((8, 8), (1, 1)), ((5, 5),))
    assert len(list(nominal.objects(nominal.user_type("cell")))) == 3
    displaced = build_problem(domain, _State(((0, 9), (8, 7)), 1), ((8, 8), (1, 1)), ((5, 5),))
    assert len(list(displaced.objects(displaced.user_type("cell")))) == 5
    text = problem_pddl(displaced)
    assert "(holding k1)" in text
    assert text.count("(handempty)") == 1  # a cube is held: handempty is only in the goal
    assert "(free c8_7)" in text  # the held cube's last cell is free


def _cubes_episode(planner, state, rng, failures, max_steps=200, blind=False):
    """A permute task's closed loop: (final state, whether End was said, the failures and disturbances seen); a
    ``blind`` planner may ask for what the state does not allow."""
    from src.task.observation import observation_dict

    surprises = 0
    planner.reset()
    for _ in range(max_steps):
        decision = planner.act(observation_dict(state, spec=planner.task))
        if decision.action == "End":
            return state, True, surprises
        state, event = world.apply_action(state, decision.action_id, decision.place, rng, failures)
        assert blind or event != Event.INVALID, (decision, state)
        state, moved = world.disturb(state, rng, failures)
        surprises += event in (Event.PICK_SLIP, Event.MISPLACE, Event.CARRY_DROP) or moved
    return state, False, surprises


@pytest.mark.slow
@pytest.mark.parametrize("n", [3, 6])
def test_replans_n_cubes_to_their_goals_through_failures(n):
    """FF-Replan on N cubes: every seeded episode (the widened failure model, people) ends with each cube home,
    and it replans once per step the world did not follow its model."""
    from src.policies.pddl import PDDLReplanner

    spec = TaskSpec("permute", (n,), "derangement", 1)
    failures = world.FailureModel(0.2, 0.2, 0.05, misplace_radius=2, carry_drop_p=0.05)
    with PDDLReplanner(spec) as planner:
        total = 0
        for seed in range(3):
            rng = np.random.default_rng(seed)
            state = world.sample_initial_state(spec, GRID, rng)
            before = planner.n_replans
            final, ended, surprises = _cubes_episode(planner, state, rng, failures)
            assert ended and final.is_solved(), (seed, final)
            assert planner.n_replans - before == surprises
            total += surprises
    assert total > 0


def test_the_open_loop_plan_never_replans_and_fails_after_a_slip():
    """One plan at the start, followed blind: without failures it solves the task; after a slipped pick it goes
    on with its plan (a Place with nothing held), never replans, and ends unsolved."""
    from src.policies.pddl import PDDLReplanner

    spec = TaskSpec("permute", (3,), "derangement", 1)
    with PDDLReplanner(spec, replan=False) as planner:
        state = world.sample_initial_state(spec, GRID, np.random.default_rng(4))
        final, ended, _ = _cubes_episode(planner, state, np.random.default_rng(0), NO_FAILURES)
        assert ended and final.is_solved()
        slips = world.FailureModel(1.0, 0.0, 0.0)  # every pick slips
        final, ended, _ = _cubes_episode(planner, state, np.random.default_rng(0), slips, blind=True)
        assert ended and not final.is_solved() and planner.n_replans == 0


_EPISODE_SCRIPT = """
import numpy as np
from src.policies.pddl import PDDLReplanner
from src.task import world
from tests.helpers import obs_of, run_episode, to_world
with PDDLReplanner() as planner:
    for seed in range(2):
        state = world.WorldState.swap(10, (1, 1), (8, 8), (5, 5), (1, 1), (8, 8))
        decisions = []
        act = planner.act
        planner.act = lambda obs: decisions.append(act(obs)) or decisions[-1]
        run_episode(planner, state, np.random.default_rng(seed), world.FailureModel(0.2, 0.2, 0.0), 0.1)
        planner.act = act
        print(seed, [(d.action, d.x, d.y) for d in decisions])
"""


@pytest.mark.slow
def test_same_plans_in_every_process():
    """Fast Downward is a program of its own: the plans do not depend on the Python process's hash seed."""
    import os
    import subprocess
    import sys

    from src import REPO_ROOT

    outputs = set()
    for hash_seed in ("0", "1"):  # a plan that hung on the hash seed would differ between two
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        done = subprocess.run(
            [sys.executable, "-c", _EPISODE_SCRIPT], cwd=REPO_ROOT, env=env, capture_output=True, text=True
        )
        assert done.returncode == 0, done.stderr[-2000:]
        outputs.add(done.stdout)
    assert len(outputs) == 1, outputs
