"""The batched world is `src.task.world` on arrays: the same outcome, row by row, for the same draws.

The scalar functions draw from an ``rng``; here they get a stand-in whose ``random()`` and
``integers(n)`` replay given uniforms (``integers(n) = floor(u * n)``, as `batch_world` maps a
uniform to a choice). Every branch is hit: slips, misplaces (with 0..8 free neighbours), invalid
picks and places, End, disturbances of any cube; and the widened failure model's options (misplaces two
cells away or onto key cells, drops on the way, finishing places, goal disturbances) one by one. Each check runs
on swap states (two cubes) and on states of 2 to 5 cubes in 5 slots, with one or two TEMP cells (a permute task).
"""

from __future__ import annotations

import numpy as np
import pytest

from src.data.generator import generate_episodes, generate_padded_batched, pad_episodes
from src.policies.expert import ExpertPolicy
from src.task import batch_world as bw
from src.task import world
from src.task.events import Event
from src.task.spec import TaskSpec, cycle_type
from src.task.world import FailureModel, WorldState

G = 6  # a small grid: cubes are often next to each other and to the edges

# Each widening option alone, and all of them together, at rates that make every branch frequent.
WIDE = {
    "radius 2": FailureModel(0.5, 0.5, 0.0, misplace_radius=2),
    "onto key cells": FailureModel(0.5, 0.5, 0.0, misplace_onto_special=True),
    "same wrong cell": FailureModel(0.5, 0.5, 0.0, misplace_same_cell=True),
    "carry drop": FailureModel(0.5, 0.3, 0.0, carry_drop_p=0.4),
    "finishing place": FailureModel(0.5, 0.1, 0.0, finish_fail_p=0.9),
    "all": FailureModel(0.5, 0.4, 0.0, 2, True, True, carry_drop_p=0.3, finish_fail_p=0.8, disturb_goal_p=0.5),
}


class ReplayRng:
    """Answers ``random()`` and ``integers(n)`` from two queues of uniforms."""

    def __init__(self, randoms, choices):
        self.randoms, self.choices = list(randoms), list(choices)

    def random(self):
        return self.randoms.pop(0)

    def integers(self, n):
        return int(self.choices.pop(0) * n)


def _random_states(n: int, rng: np.random.Generator) -> list[WorldState]:
    states = []
    for _ in range(n):
        cells = rng.choice(G * G, size=5, replace=False)
        a, b, t, a0, b0 = (divmod(int(c), G) for c in cells)
        # Often put cubes on key cells, as real episodes do.
        if rng.random() < 0.3:
            a = a0
        if rng.random() < 0.3 and a != b0:
            b = b0
        # And the layouts only the widened model makes: B on TEMP, A on B's start, B on A's start.
        r = rng.random()
        if r < 0.1 and a != t:
            b = t
        elif r < 0.2 and b != b0:
            a = b0
        elif r < 0.3 and a != a0:
            b = a0
        held = int(rng.choice([world.NONE, world.CUBE_A, world.CUBE_B]))
        states.append(WorldState.swap(G, a, b, t, a0, b0, held))
    return states


SLOTS = 5  # the permute states' cube slots


def _random_cube_states(n: int, rng: np.random.Generator) -> list[WorldState]:
    """States of 2 to SLOTS cubes with one or two TEMP cells: cubes often on their goals, on other starts, on a
    TEMP, as episodes of every failure model make them."""
    states = []
    for _ in range(n):
        k, t = int(rng.integers(2, SLOTS + 1)), int(rng.integers(1, 3))
        cells = [divmod(int(c), G) for c in rng.choice(G * G, size=2 * k + t, replace=False)]
        starts, temps, elsewhere = cells[:k], cells[k : k + t], cells[k + t :]
        perm = rng.permutation(k)
        goals = [starts[j] for j in perm]
        cubes = []
        for i in range(k):
            r = rng.random()
            options = [goals[i], starts[i], temps[int(rng.integers(t))], starts[int(rng.integers(k))], elsewhere[i]]
            choice = options[0 if r < 0.35 else 1 if r < 0.6 else 2 if r < 0.7 else 3 if r < 0.8 else 4]
            cubes.append(choice if choice not in cubes else elsewhere[i] if elsewhere[i] not in cubes else None)
        if None in cubes:
            continue
        held = int(rng.integers(-1, k))
        states.append(WorldState(G, tuple(cubes), tuple(starts), tuple(goals), tuple(temps), held))
    return states


def _states(kind: str, n: int, rng) -> list[WorldState]:
    return _random_states(n, rng) if kind == "swap" else _random_cube_states(n, rng)


def _batch(states: list[WorldState]) -> bw.BatchState:
    return bw.BatchState.from_states(states, slots=max(s.n for s in states))


def _tasked(states: list[WorldState]) -> dict[int, list[int]]:
    """The states' indexes by TEMP count: a batch holds one TEMP count."""
    by = {}
    for i, s in enumerate(states):
        by.setdefault(len(s.temps), []).append(i)
    return by


KINDS = ["swap", "cubes"]
PERMUTE = TaskSpec("permute", (2, 3, 4, 5), "any", 1)


def _random_decisions(states, rng):
    actions, places = [], []
    for s in states:
        action = int(rng.integers(4 if s.n == 2 and len(s.temps) == 1 else world.num_actions(SLOTS) + 1))
        r = rng.random()
        if r < 0.1:
            place = None
        elif r < 0.2:
            place = (int(rng.integers(-1, G + 1)), int(rng.integers(-1, G + 1)))  # maybe off the grid
        elif r < 0.3:
            others = [s.cubes[i] for i in s.resting()]
            place = others[int(rng.integers(len(others)))] if others else None  # on another cube: invalid
        else:
            place = divmod(int(rng.integers(G * G)), G)
        actions.append(action)
        places.append(place)
    return actions, places


@pytest.mark.parametrize("kind", KINDS)
def test_batch_state_round_trips_and_observes_like_world_state(kind):
    states = _states(kind, 300, np.random.default_rng(0))
    for rows in _tasked(states).values():
        mine = [states[i] for i in rows]
        batch = _batch(mine)
        assert [batch.row(i) for i in range(len(mine))] == mine
        layout = world.SWAP_LAYOUT if kind == "swap" else bw.ObsLayout(SLOTS + 1, len(mine[0].temps))
        assert (batch.observation(layout) == np.array([s.observation(layout) for s in mine])).all()
        assert (batch.is_solved() == np.array([s.is_solved() for s in mine])).all()


@pytest.mark.parametrize("kind", KINDS)
def test_expert_actions_equal_world_expert_action(kind):
    states = _states(kind, 3000, np.random.default_rng(1))
    spec = TaskSpec() if kind == "swap" else PERMUTE
    seen = set()
    for rows in _tasked(states).values():
        mine = [states[i] for i in rows]
        action, place = bw.expert_actions(_batch(mine), spec)
        for i, s in enumerate(mine):
            a, p = world.expert_action(s, spec)
            assert action[i] == a, (s, a, action[i])
            assert place[i] == (-1 if p is None else p[0] * G + p[1]), (s, p, place[i])
            seen.add(a if a in (world.PLACE, world.END) else "pick")
    assert {"pick", world.PLACE} <= seen and (kind == "swap" or world.END in seen)


def _finishing_decisions(states, actions, places, rng):
    """Turn a fifth of the Place decisions into the place that completes the swap, where the state allows."""
    for i, s in enumerate(states):
        if actions[i] == world.PLACE and rng.random() < 0.2 and s.held != world.NONE:
            if s.held == world.CUBE_A and s.b == s.a0:
                places[i] = s.b0
            elif s.held == world.CUBE_B and s.a == s.b0:
                places[i] = s.a0


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(
    "failures",
    [FailureModel(p, p, 0.0) for p in (0.0, 0.5, 1.0)] + list(WIDE.values()),
    ids=["p0", "p0.5", "p1"] + list(WIDE),
)
def test_apply_actions_equals_world_apply_action(failures, kind):
    rng = np.random.default_rng(2)
    p_fail = failures.place_fail_p
    states = _states(kind, 3000, rng)
    actions, places = _random_decisions(states, rng)
    if kind == "swap":
        _finishing_decisions(states, actions, places, rng)
    else:  # a fifth of the places: onto the held cube's goal (which finishes where the others are home)
        for i, s in enumerate(states):
            if actions[i] == world.PLACE and s.held != world.NONE and rng.random() < 0.2:
                places[i] = s.goals[s.held]
    u_fail, u_choice = rng.random(len(states)), rng.random(len(states))
    seen = set()
    for rows in _tasked(states).values():
        mine = [states[i] for i in rows]
        place_xy = np.array([places[i] if places[i] is not None else (-1, -1) for i in rows])
        nxt, event = bw.apply_actions(
            _batch(mine), np.array([actions[i] for i in rows]), place_xy, failures, u_fail[rows], u_choice[rows]
        )
        for j, i in enumerate(rows):
            replay = ReplayRng([u_fail[i]], [u_choice[i]])
            expected, ev = world.apply_action(states[i], actions[i], places[i], replay, failures)
            assert nxt.row(j) == expected, (i, states[i], actions[i], places[i])
            assert event[j] == ev
            seen.add(ev)
    want = {Event.OK, Event.INVALID} | ({Event.PICK_SLIP, Event.MISPLACE} if p_fail > 0 else set())
    assert seen == want | ({Event.CARRY_DROP} if failures.carry_drop_p else set())


def _placements(failures: FailureModel, n: int, seed: int):
    """``n`` valid places from random states under ``failures``: (state, target, landed cell, event)."""
    rng = np.random.default_rng(seed)
    out = []
    for s in (s for s in _random_states(n * 3, rng) if s.held != world.NONE):
        other = s.b if s.held == world.CUBE_A else s.a
        target = divmod(int(rng.integers(G * G)), G)
        if target == other:
            continue
        nxt, event = world.apply_action(s, world.PLACE, target, rng, failures)
        out.append((s, target, nxt.a if s.held == world.CUBE_A else nxt.b, event))
    return out[:n]


def _chebyshev(c1, c2) -> int:
    return max(abs(c1[0] - c2[0]), abs(c1[1] - c2[1]))


def test_each_widening_option_changes_where_a_place_landing_lands():
    """What each option promises, seen in the landing cells: radius 2 reaches two cells away, key cells only
    with misplace_onto_special, the same wrong cell every time with misplace_same_cell, drops near the path,
    and the finishing place at finish_fail_p."""
    narrow = _placements(FailureModel(0.0, 1.0, 0.0), 3000, 10)
    assert {_chebyshev(t, c) for _, t, c, e in narrow if e == Event.MISPLACE} == {1}
    assert not any(c in s.key_cells() for s, _, c, e in narrow if e == Event.MISPLACE)

    wide = _placements(FailureModel(0.0, 1.0, 0.0, misplace_radius=2, misplace_onto_special=True), 3000, 10)
    assert {_chebyshev(t, c) for _, t, c, e in wide if e == Event.MISPLACE} == {1, 2}
    assert any(c in s.key_cells() for s, _, c, e in wide if e == Event.MISPLACE)

    # The same state and target, many draws: one landing cell with misplace_same_cell, several without.
    s = WorldState.swap(G, (2, 2), (4, 4), (0, 5), (2, 2), (4, 4), held=world.CUBE_A)
    for same, want in ((True, 1), (False, 7)):  # 8 neighbours less A's start
        fm = FailureModel(0.0, 1.0, 0.0, misplace_same_cell=same)
        rng = np.random.default_rng(11)
        landed = {world.apply_action(s, world.PLACE, (1, 3), rng, fm)[0].a for _ in range(300)}
        assert len(landed) == want, landed

    drops = _placements(FailureModel(0.0, 0.0, 0.0, carry_drop_p=1.0), 3000, 12)
    assert {e for *_, e in drops} == {Event.CARRY_DROP}
    for s, target, cell, _ in drops:
        source = s.a if s.held == world.CUBE_A else s.b
        path = {world.path_cell(source, target, t) for t in np.linspace(0, 0.999, 200)}
        assert cell != target and min(_chebyshev(cell, q) for q in path) <= 1

    # finish_fail_p: the place completing the swap fails at its own rate, any other at place_fail_p (0).
    done = WorldState.swap(G, (2, 2), (1, 1), (0, 5), (1, 1), (2, 2), held=world.CUBE_A)
    rng = np.random.default_rng(13)
    fm = FailureModel(0.0, 0.0, 0.0, finish_fail_p=0.5)
    finish = [world.apply_action(done, world.PLACE, (2, 2), rng, fm)[1] for _ in range(2000)]
    other = [world.apply_action(done, world.PLACE, (3, 3), rng, fm)[1] for _ in range(500)]
    assert 0.45 < np.mean([e == Event.MISPLACE for e in finish]) < 0.55
    assert set(other) == {Event.OK}


def test_misplace_lands_where_world_would_for_every_choice():
    """All 8 neighbour slots, edge and corner targets, and targets next to blocked cells."""
    rng = np.random.default_rng(3)
    failures = FailureModel(0.0, 1.0, 0.0)
    states = [s for s in _random_states(4000, rng) if s.held != world.NONE]
    places = []
    for s in states:
        other = s.b if s.held == world.CUBE_A else s.a
        place = divmod(int(rng.integers(G * G)), G)
        places.append(place if place != other else s.temp if s.temp != other else s.a0)
    u = rng.random(len(states))
    nxt, event = bw.apply_actions(
        _batch(states),
        np.full(len(states), world.PLACE),
        np.array(places),
        failures,
        np.zeros(len(states)),
        u,
    )
    for i, s in enumerate(states):
        expected, ev = world.apply_action(s, world.PLACE, places[i], ReplayRng([0.0], [u[i]]), failures)
        assert nxt.row(i) == expected and event[i] == ev
    assert (event == Event.MISPLACE).mean() > 0.9


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("goal_p", [0.0, 0.6])
def test_disturb_equals_world_disturb(goal_p, kind):
    rng = np.random.default_rng(4)
    failures = FailureModel(0.0, 0.0, 0.5, disturb_goal_p=goal_p)
    states = _states(kind, 3000, rng)
    goal_moves = total = 0
    moved_rate = []
    for rows in _tasked(states).values():
        mine = [states[i] for i in rows]
        batch = _batch(mine)
        k = batch.slots
        u = rng.random((bw.step_draws(failures, k) - 2, len(mine)))
        nxt, moved = bw.disturb(batch, failures, u)
        moved_rate.append(moved)
        for i, s in enumerate(mine):
            # The replayed draws in world.disturb's order: whether and which cube and where; then the goal draws.
            randoms, choices = [u[0, i]], [u[1, i], u[2, i]] if u[0, i] < 0.5 else []
            if goal_p:
                randoms += [u[3 + c, i] for c in range(s.n)]
                choices += [u[3 + k + c, i] for c in range(s.n)]
            expected, was_moved = world.disturb(s, ReplayRng(randoms, choices), failures)
            assert nxt.row(i) == expected and moved[i] == was_moved
            goal_moves += was_moved and u[0, i] >= 0.5
            total += 1
    rate = np.concatenate(moved_rate).mean()
    assert 0.4 < rate < (0.6 if not goal_p else 0.95)
    assert (goal_moves > 100) == bool(goal_p)


def test_apply_actions_rejects_negative_action_ids():
    s = _batch(_random_states(2, np.random.default_rng(5)))
    with pytest.raises(ValueError, match="action must be action ids >= 0"):
        bw.apply_actions(s, np.array([0, -2]), np.zeros((2, 2), int), FailureModel(), np.zeros(2), np.zeros(2))


def test_initial_states_are_distinct_and_uniform():
    s = bw.sample_initial_states(TaskSpec(), 60_000, 10, np.random.default_rng(6))
    a, b, temp = s.cubes[:, 0], s.cubes[:, 1], s.temps[:, 0]
    assert ((a != b) & (a != temp) & (b != temp)).all()
    assert (s.goals == s.starts[:, ::-1]).all(), "the swap: each cube's goal is the other's start"
    for cells in (a, b, temp):
        counts = np.bincount(cells, minlength=100)
        # 600 expected per cell; 5 sigma of a binomial is ~122.
        assert counts.min() > 600 - 125 and counts.max() < 600 + 125


@pytest.mark.parametrize("goals", ["derangement", "any", ((2,), (3,)), ((2, 2), (4,))], ids=str)
def test_permute_initial_states_draw_the_goal_family(goals):
    """Distinct cells, goals a permutation of the starts, the cube counts drawn uniformly, and the family's
    cycle types only: no fixed point for derangement, some for any; a listed cycle type with fixed points."""
    sizes = (4, 5) if goals == ((2, 2), (4,)) else (2, 3, 4, 5)
    spec = TaskSpec("permute", sizes, goals, 2)
    spec.check(10)
    s = bw.sample_initial_states(spec, 20_000, 10, np.random.default_rng(9))
    counts = np.bincount(s.n, minlength=6)[min(sizes) :]
    p = 1 / len(sizes)
    assert (abs(counts - 20_000 * p) < 5 * np.sqrt(20_000 * p * (1 - p))).all()
    types = set()
    for i in range(0, 20_000, 7):
        row = s.row(i)
        cells = [*row.starts, *row.temps]
        assert len(set(cells)) == len(cells) and sorted(row.goals) == sorted(row.starts) and row.cubes == row.starts
        types.add(cycle_type([row.starts.index(g) for g in row.goals]))
    if goals == "derangement":  # every cube moves: the cycles cover all n cubes
        assert {(2,), (3,), (2, 2), (4,), (3, 2), (5,)} == types
    elif goals == "any":
        assert () in types and (5,) in types and (2,) in types
    else:
        assert types == set(goals)


@pytest.mark.parametrize(
    "failures",
    [
        FailureModel(0.3, 0.3, 0.0),
        FailureModel(0.3, 0.3, 0.15),
        FailureModel(0.3, 0.3, 0.05, 2, True, True, carry_drop_p=0.1, finish_fail_p=0.5, disturb_goal_p=0.1),
    ],
    ids=["failures", "disturbances", "widened"],
)
def test_batched_episodes_are_expert_episodes(failures):
    """The expert, fed each recorded observation sequence, makes exactly the recorded decisions,
    and every episode ends swapped (a permute task's: `test_permute_episodes_are_expert_episodes`)."""
    d = generate_padded_batched(1500, 10, failures, seed=7, max_len=60)
    expert = ExpertPolicy(10)
    for i in range(len(d["lengths"])):
        n = int(d["lengths"][i])
        assert 7 <= n <= 60
        assert (d["action"][i, n:] == -1).all() and (d["obs"][i, n:] == 0).all()
        expert.reset()
        for t in range(n):
            ax, ay, bx, by, grip, tx, ty = (int(v) for v in d["obs"][i, t])
            dec = expert.act({"cube_a": (ax, ay), "cube_b": (bx, by), "gripper_full": bool(grip), "temp": (tx, ty)})
            assert dec.action_id == d["action"][i, t]
            assert (dec.place or (-1, -1)) == tuple(d["place"][i, t])
        a0, b0 = tuple(d["obs"][i, 0, :2]), tuple(d["obs"][i, 0, 2:4])
        last = d["obs"][i, n - 1]
        assert tuple(last[:2]) == b0 and tuple(last[2:4]) == a0 and last[4] == 0
    assert not (d["event"] == Event.INVALID).any()  # the expert never asks for the impossible, widened or not


def test_batched_statistics_match_the_reference_generator():
    """Failure rates at their probabilities (5 sigma), and the length distribution of the reference."""
    p_pick, p_place = 0.2, 0.35
    failures = FailureModel(p_pick, p_place, 0.0)
    d = generate_padded_batched(20_000, 10, failures, seed=8)
    real = d["action"] >= 0
    action, event = d["action"][real], d["event"][real]
    for kinds, code, p in (
        ((world.PICK_A, world.PICK_B), Event.PICK_SLIP, p_pick),
        ((world.PLACE,), Event.MISPLACE, p_place),
    ):
        mask = np.isin(action, kinds)
        observed = (event[mask] == code).mean()
        assert abs(observed - p) < 5 * np.sqrt(p * (1 - p) / mask.sum()), (code, observed)
    assert not (event == Event.INVALID).any()
    ref = pad_episodes(generate_episodes(4000, 10, failures, seed=8), 30)["lengths"]
    # Mean lengths agree within 5 standard errors of the difference.
    se = np.sqrt(d["lengths"].var() / len(d["lengths"]) + ref.var() / len(ref))
    assert abs(d["lengths"].mean() - ref.mean()) < 5 * se


def test_batched_generator_is_seeded_and_keeps_the_length_window():
    failures = FailureModel(0.5, 0.5, 0.0)
    one = generate_padded_batched(300, 10, failures, seed=[1, 3], min_len=31, max_len=100)
    two = generate_padded_batched(300, 10, failures, seed=[1, 3], min_len=31, max_len=100)
    other = generate_padded_batched(300, 10, failures, seed=[2, 3], min_len=31, max_len=100)
    assert all((one[k] == two[k]).all() for k in one)
    assert not (one["obs"] == other["obs"]).all()
    assert one["lengths"].min() >= 31 and one["lengths"].max() <= 100 and len(one["lengths"]) == 300


@pytest.mark.parametrize("generator", ["reference", "batched"])
def test_permute_episodes_are_expert_episodes(generator):
    """A permute task's episodes (2 to 5 cubes, the widened model with people): the expert, fed each recorded
    observation, makes the recorded decision, and every episode ends with each cube on its goal."""
    from src.data.generator import GENERATORS
    from src.task.spec import ObsLayout

    spec = TaskSpec("permute", (2, 3, 4, 5), "derangement", 2)
    failures = FailureModel(0.3, 0.3, 0.05, 2, True, False, carry_drop_p=0.1, disturb_goal_p=0.02)
    d = GENERATORS[generator](400, 10, failures, [7, 1], 1, 200, task=spec)
    layout = ObsLayout(5, 2)
    expert = ExpertPolicy(10, spec)
    for i in range(len(d["lengths"])):
        n = int(d["lengths"][i])
        for t in range(n):
            row = [int(v) for v in d["obs"][i, t]]
            k = sum(1 for j in range(5) if row[2 * j] >= 0)
            obs = {
                "cubes": [tuple(row[2 * j : 2 * j + 2]) for j in range(k)],
                "goals": [tuple(row[layout.goal_column(j) : layout.goal_column(j) + 2]) for j in range(k)],
                "temps": [tuple(row[layout.temp_column(j) : layout.temp_column(j) + 2]) for j in range(2)],
                "held": None if row[layout.held_column] < 0 else row[layout.held_column],
            }
            dec = expert.act(obs)
            assert dec.action_id == d["action"][i, t] and (dec.place or (-1, -1)) == tuple(d["place"][i, t])
        assert obs["cubes"] == obs["goals"] and obs["held"] is None, "ends with every cube home"
    assert not (d["event"] == Event.INVALID).any()
