"""The expert generator: task invariants, failure statistics, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from src.data.generator import generate_episodes, run_expert_episode
from src.task import world
from src.task.events import Event
from src.task.spec import TaskSpec
from src.task.world import CUBE_A, CUBE_B, END, PICK_A, PICK_B, PLACE, FailureModel, WorldState


def _replay_states(ep) -> list[tuple]:
    return [tuple(o) for o in ep.obs]


@pytest.mark.parametrize("disturb_p", [0.0, 0.2])
def test_every_episode_swaps_and_keeps_cells_consistent(disturb_p):
    rng = np.random.default_rng(0)
    failures = FailureModel(0.3, 0.3, disturb_p)
    for _ in range(500):
        ep = run_expert_episode(10, rng, failures)
        final = ep.final
        assert final.a == final.b0 and final.b == final.a0 and final.held == world.NONE
        assert ep.action[-1] == END and (ep.action[:-1] != END).all()
        for ax, ay, bx, by, grip, tx, ty in ep.obs:
            assert (ax, ay) != (bx, by), "two cubes share a cell"
            # TEMP is free unless A is parked there; B never rests on it.
            assert (bx, by) != (tx, ty)
            assert all(0 <= v < 10 for v in (ax, ay, bx, by, tx, ty))
        # Place steps carry a target inside the grid; other steps carry none.
        is_place = ep.action == PLACE
        assert (ep.place[is_place] >= 0).all() and (ep.place[~is_place] == -1).all()


def test_initial_cells_are_distinct_and_temp_is_free():
    rng = np.random.default_rng(1)
    for _ in range(2000):
        s = world.sample_initial_state(TaskSpec(), 10, rng)
        assert len({s.a, s.b, s.temp}) == 3


def test_failure_frequency_matches_failure_p():
    """Pick slips and misplaces occur at their probabilities (binomial 5-sigma tolerance)."""
    p_pick, p_place = 0.2, 0.35
    rng = np.random.default_rng(2)
    eps = [run_expert_episode(10, rng, FailureModel(p_pick, p_place, 0.0)) for _ in range(4000)]
    action = np.concatenate([e.action for e in eps])
    event = np.concatenate([e.event for e in eps])
    picks = np.isin(action, (PICK_A, PICK_B))
    places = action == PLACE
    for mask, code, p in ((picks, Event.PICK_SLIP, p_pick), (places, Event.MISPLACE, p_place)):
        n = mask.sum()
        observed = (event[mask] == code).mean()
        assert abs(observed - p) < 5 * np.sqrt(p * (1 - p) / n), (observed, p, n)
    assert not (event == Event.INVALID).any(), "the expert never issues an impossible action"


def test_disturbance_frequency_matches_disturb_p():
    rng = np.random.default_rng(3)
    eps = [run_expert_episode(10, rng, FailureModel(0.0, 0.0, 0.15)) for _ in range(3000)]
    moved = np.concatenate([e.disturbed[:-1] for e in eps])  # no disturbance after End
    assert abs(moved.mean() - 0.15) < 5 * np.sqrt(0.15 * 0.85 / len(moved))


def test_failed_pick_is_retried_and_misplace_is_repicked():
    """Listing 2 of the paper: the expert repeats a slipped pick; re-picks a misplaced cube."""
    rng = np.random.default_rng(4)
    seen_slip = seen_misplace = False
    for _ in range(300):
        ep = run_expert_episode(10, rng, FailureModel(0.3, 0.3, 0.0))
        for t in range(len(ep) - 1):
            if ep.event[t] == Event.PICK_SLIP:
                seen_slip = True
                assert ep.action[t + 1] == ep.action[t]
                assert (ep.obs[t + 1] == ep.obs[t]).all()
            if ep.event[t] == Event.MISPLACE:
                seen_misplace = True
                held_before = ep.action[t - 1]  # the pick that led to this place
                assert ep.action[t + 1] == held_before
                assert tuple(ep.place[t + 2]) == tuple(ep.place[t]) or ep.event[t + 1] != 0
    assert seen_slip and seen_misplace


def test_nominal_episode_is_the_papers_listing_1():
    rng = np.random.default_rng(5)
    ep = run_expert_episode(10, rng, FailureModel(0.0, 0.0, 0.0))
    a0, b0, temp = tuple(ep.obs[0, 0:2]), tuple(ep.obs[0, 2:4]), tuple(ep.obs[0, 5:7])
    assert list(ep.action) == [PICK_A, PLACE, PICK_B, PLACE, PICK_A, PLACE, END]
    assert [tuple(ep.place[t]) for t in (1, 3, 5)] == [temp, a0, b0]
    # The gripper bit follows the picks; a held cube reports its last resting cell.
    assert list(ep.obs[:, 4]) == [0, 1, 0, 1, 0, 1, 0]
    assert tuple(ep.obs[1, 0:2]) == a0


def test_same_seed_same_data_different_seed_different_data():
    f = FailureModel(0.2, 0.2, 0.05)
    a = generate_episodes(50, 10, f, seed=[7, 0])
    b = generate_episodes(50, 10, f, seed=[7, 0])
    c = generate_episodes(50, 10, f, seed=[8, 0])
    assert all((x.obs == y.obs).all() and (x.action == y.action).all() for x, y in zip(a, b, strict=True))
    assert any(len(x) != len(y) or (x.obs != y.obs).any() for x, y in zip(a, c, strict=True))


def test_length_window_is_respected():
    eps = generate_episodes(40, 10, FailureModel(0.5, 0.5, 0.0), seed=0, min_len=31, max_len=100)
    assert all(31 <= len(e) <= 100 for e in eps)


def test_apply_action_rejects_impossible_decisions():
    rng = np.random.default_rng(0)
    s = WorldState.swap(5, (0, 0), (4, 4), (2, 2), (0, 0), (4, 4))
    none = FailureModel(0.0, 0.0, 0.0)
    assert world.apply_action(s, PLACE, (1, 1), rng, none) == (s, Event.INVALID)  # nothing held
    held = world.apply_action(s, PICK_B, None, rng, none)[0]
    assert held.held == CUBE_B
    assert world.apply_action(held, PICK_A, None, rng, none) == (held, Event.INVALID)
    assert world.apply_action(held, PLACE, (0, 0), rng, none) == (held, Event.INVALID)  # on cube A
    assert held.held != CUBE_A
