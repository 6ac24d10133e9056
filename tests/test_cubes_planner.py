"""N cubes: the task's settings and their checks, the planner contract for any cube count, the two networks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from src.data.encoding import SetEncoder, SlotsEncoder, encoder_from_config, with_reports
from src.data.generator import run_expert_episode
from src.envs.grid import GridWorld
from src.models.networks import RecurrentNet, SetRecurrentNet
from src.policies.expert import ExpertPolicy
from src.policies.lstm import Planner, SetStep, SingleStep
from src.task import world
from src.task.decision import Decision
from src.task.observation import REPORT_LABELS
from src.task.spec import ObsLayout, TaskError, TaskSpec, cycle_type, min_moves, permutation_of_type
from src.task.world import FailureModel

SPEC = TaskSpec("permute", (2, 3, 4), "derangement", 1)


@pytest.mark.parametrize(
    "spec,named",
    [
        (TaskSpec("permute", (1,)), "task.n_cubes=1 is not allowed; a task has 2 to 6 cubes"),
        (TaskSpec("permute", (2, 7)), "task.n_cubes=7 is not allowed; a task has 2 to 6 cubes"),
        (TaskSpec("permute", (3,), "derangement", 0), "task.n_temps=0 is not allowed; it must be an integer >= 1"),
        (TaskSpec("permute", (3,), "nope"), "task.goals='nope' is not allowed; choose one of ['derangement', 'any']"),
        (TaskSpec("permute", (3,), ((1,),)), "a cycle type lists cycle lengths of at least 2"),
        (TaskSpec("permute", (2, 3), ((3,),)), "has no cycle type that 2 cubes can make"),
        (TaskSpec("tower", (3,)), "task.name='tower' is not allowed"),
    ],
)
def test_a_bad_task_setting_is_named_in_one_line(spec, named):
    with pytest.raises(TaskError) as refused:
        spec.check(10)
    assert named in str(refused.value) and "\n" not in str(refused.value)


def test_more_cubes_than_free_cells_is_refused():
    with pytest.raises(TaskError, match="needs more cells than the 3x3 grid has free"):
        TaskSpec("permute", (6,), "any", 3).check(3)
    TaskSpec("permute", (6,), "any", 2).check(3)  # 6 cubes, 2 TEMP cells and a free cell: 9


def test_cycle_types_and_the_fewest_moves():
    assert cycle_type((1, 0)) == (2,) and min_moves((1, 0)) == 3  # the swap: A to TEMP, B, A
    perm = permutation_of_type((3, 2), [4, 0, 2, 1, 3])
    assert cycle_type(perm) == (3, 2) and min_moves(perm) == 4 + 3
    assert cycle_type((0, 1, 2)) == () and min_moves((0, 1, 2)) == 0


def test_decisions_name_their_cube_and_keep_the_swap_ids():
    assert Decision("PickA").action_id == world.PICK_A and Decision("PickB").action_id == world.PICK_B
    assert [Decision("Pick", cube=i).action_id for i in range(6)] == [0, 1, 4, 5, 6, 7]
    assert Decision("Place", 3, 4).action_id == world.PLACE and Decision("End").action_id == world.END
    assert Decision.of_action(5, swap=False) == Decision("Pick", cube=3) and str(Decision("Pick", cube=3)) == "Pick(3)"
    assert Decision.of_action(1) == Decision("PickB")


def _episode_observations(spec: TaskSpec, seed: int) -> tuple[list[dict], list[int]]:
    """An expert episode through the grid world's observation dicts (with reports), and the expert's actions."""
    env, expert = GridWorld(10, FailureModel(0.3, 0.3, 0.1), task=spec), ExpertPolicy(10, spec)
    obs, seen, actions = env.reset(seed=seed), [], []
    expert.reset()
    while True:
        seen.append(obs)
        d = expert.act(obs)
        actions.append(d.action_id)
        obs, info = env.step(d)
        if info.done:
            return seen, actions


def test_the_grid_world_gives_the_generators_episodes():
    """`GridWorld` with a permute task and the expert on its observation dicts make the episode the generator
    makes from the same seed, observation for observation."""
    from src.task.spec import layout_of

    for seed in range(10):
        ep = run_expert_episode(10, np.random.default_rng(seed), FailureModel(0.3, 0.3, 0.1), task=SPEC)
        seen, actions = _episode_observations(SPEC, seed)
        layout = layout_of(SPEC)
        for obs, row in zip(seen, ep.obs, strict=True):
            state = world.WorldState(
                10, tuple(obs["cubes"]), tuple(obs["goals"]), tuple(obs["goals"]), tuple(obs["temps"]),
                world.NONE if obs["held"] is None else obs["held"],
            )  # fmt: skip
            assert state.observation(layout) == tuple(int(v) for v in row)
        assert actions == ep.action.tolist()


@pytest.mark.parametrize("kind", ["set", "set+goal_bits", "set+end_gate", "slots"])
def test_one_step_at_a_time_equals_the_full_sequence(kind):
    """The planner, fed one N-cube observation dict at a time, decides as the network over the encoded sequence."""
    torch.manual_seed(0)
    if kind.startswith("set"):
        enc = SetEncoder(10, slots=4, failure_signal=True, goal_bits=kind.endswith("goal_bits"))
        gate = kind.endswith("end_gate")
        net = SetRecurrentNet(enc.token_size, enc.global_size, 10, hidden_size=16, d_model=16, heads=2, end_gate=gate)
        for norm in (m for m in net.modules() if isinstance(m, torch.nn.LayerNorm)):  # as a trained one: not 1 and 0
            torch.nn.init.uniform_(norm.weight, 0.5, 1.5)
            torch.nn.init.uniform_(norm.bias, -0.3, 0.3)
    else:
        enc = SlotsEncoder(10, slots=4, failure_signal=True)
        net = RecurrentNet(enc.input_size, 10, hidden_size=16, num_actions=world.num_actions(4))
    spec = TaskSpec("permute", (4,), "derangement", 1)
    ep = run_expert_episode(10, np.random.default_rng(3), FailureModel(0.3, 0.3, 0.1), task=spec)
    seq = with_reports(ep.obs[None], ep.event[None], ep.action[None])
    with torch.no_grad():
        a, x, y, _ = net(enc.encode(torch.from_numpy(seq.astype(np.int64))))
    # The NumPy step's scores are the network's, to float32 rounding (its folded LayerNorms included).
    step = SetStep(net) if kind.startswith("set") else SingleStep(net)
    state, rows = step.initial_state(), enc.encode(torch.from_numpy(seq.astype(np.int64)))[0].numpy()
    for t, row in enumerate(rows):
        (scores, px, py), state = step(row, state)
        for got, want in ((scores, a), (px, x), (py, y)):
            assert np.allclose(got, want[0, t].numpy(), atol=1e-5), t
    planner = Planner(net, enc, task=spec)
    planner.reset()
    layout = ObsLayout(4, 1)
    for t, row in enumerate(seq[0]):
        row = [int(v) for v in row]
        obs = {
            "cubes": [tuple(row[2 * j : 2 * j + 2]) for j in range(4)],
            "goals": [tuple(row[layout.goal_column(j) : layout.goal_column(j) + 2]) for j in range(4)],
            "temps": [tuple(row[layout.temp_column(0) : layout.temp_column(0) + 2])],
            "held": None if row[layout.held_column] < 0 else row[layout.held_column],
            "last_report": REPORT_LABELS[row[-1]],
        }
        d = planner.act(obs)
        expected = int(a[0, t].argmax())
        assert d.action_id == expected
        if expected == world.PLACE:
            assert (d.x, d.y) == (int(x[0, t].argmax()), int(y[0, t].argmax()))


def test_goal_bits_say_which_cube_is_home_and_whose_goal_is_taken():
    """Cube 0 home, cube 1 on cube 2's goal, cube 2 held over cube 1's goal (a held cube rests nowhere: that goal is
    free), the fourth slot empty; the batch and the one-row encoders agree."""
    layout, enc = ObsLayout(4, 1), SetEncoder(10, slots=4, goal_bits=True)
    row = [1, 1, 5, 5, 3, 3, -1, -1, 2, 9, 9, 1, 1, 3, 3, 5, 5, -1, -1]  # cubes, held, temp, goals
    assert len(row) == layout.width
    one = enc.encode_one(tuple(row)).reshape(-1)[: 4 * enc.token_size].reshape(4, enc.token_size)
    batch = enc.encode(torch.tensor([row])).numpy()[0, : 4 * enc.token_size].reshape(4, enc.token_size)
    np.testing.assert_array_equal(one, batch)
    # [home, goal_taken, held, present] per cube
    assert one[:, -4:].tolist() == [[1, 0, 0, 1], [0, 0, 0, 1], [0, 1, 1, 1], [0, 0, 0, 0]]
    assert enc.config()["goal_bits"] is True and "goal_bits" not in SetEncoder(10, slots=4).config()
    assert encoder_from_config(enc.config()).token_size == enc.token_size == SetEncoder(10, slots=4).token_size + 2


def test_the_set_network_ignores_the_cubes_order_and_runs_any_count():
    """Permuting the cube tokens permutes the pick scores and leaves the rest; a network built on 4 slots runs on
    6 cubes (its input's width says how many)."""
    torch.manual_seed(1)
    enc = SetEncoder(10, slots=6, failure_signal=True)
    net = SetRecurrentNet(enc.token_size, enc.global_size, 10, hidden_size=16, d_model=16, heads=2).eval()
    spec = TaskSpec("permute", (6,), "derangement", 1)
    ep = run_expert_episode(10, np.random.default_rng(5), FailureModel(0.3, 0.3, 0.0), task=spec)
    obs = torch.from_numpy(with_reports(ep.obs[None], ep.event[None], ep.action[None]).astype(np.int64))
    order = [3, 0, 5, 1, 4, 2]
    layout = ObsLayout(6, 1)
    cols = [c for j in order for c in (2 * j, 2 * j + 1)]
    goal_cols = [c for j in order for c in (layout.goal_column(j), layout.goal_column(j) + 1)]
    shuffled = obs.clone()
    shuffled[..., :12] = obs[..., cols]
    shuffled[..., layout.goal_column(0) : layout.goal_column(0) + 12] = obs[..., goal_cols]
    held = obs[..., layout.held_column]
    shuffled[..., layout.held_column] = torch.where(
        held >= 0, torch.tensor([order.index(h) for h in range(6)])[held.clamp(min=0)], held
    )
    with torch.no_grad():
        a, x, y, _ = net(enc.encode(obs))
        b, bx, by, _ = net(enc.encode(shuffled))
    picks = lambda logits: torch.cat([logits[..., :2], logits[..., 4:]], dim=-1)  # noqa: E731
    torch.testing.assert_close(picks(b), picks(a)[..., order], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(b[..., 2:4], a[..., 2:4], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close((bx, by), (x, y), atol=1e-5, rtol=1e-5)
    assert a.shape[-1] == world.num_actions(6)


def _planner(kind: str, slots: int = 4) -> Planner:
    torch.manual_seed(0)
    if kind == "set":
        enc = SetEncoder(10, slots=slots, failure_signal=True)
        net = SetRecurrentNet(enc.token_size, enc.global_size, 10, hidden_size=8, d_model=8, heads=2)
    else:
        enc = SlotsEncoder(10, slots=slots, failure_signal=True)
        net = RecurrentNet(enc.input_size, 10, hidden_size=8, num_actions=world.num_actions(slots))
    return Planner(net, enc, task=TaskSpec("permute", tuple(range(2, slots + 1)), "derangement", 1))


GOOD = {"cubes": [(1, 1), (2, 2), (3, 3)], "goals": [(2, 2), (3, 3), (1, 1)], "temps": [(9, 9)], "held": None,
        "last_report": "ok"}  # fmt: skip
BAD = [
    ({"cubes": [(1, 1)], "goals": [(1, 1)]}, "observation has 1 cubes; this planner takes 2 to"),
    ({"goals": [(2, 2), (3, 3)]}, "2 goals for 3 cubes"),
    ({"goals": [(2, 2), (2, 2), (1, 1)]}, "repeat a cell"),
    ({"cubes": [(1, 1), (1, 1), (3, 3)]}, "two cubes on one cell"),
    ({"goals": [(2, 2), (3, 3), (4, 4)]}, "not a permutation of the cubes' start cells"),
    ({"held": 3}, "held"),
    ({"temps": [(9, 9), (8, 8)]}, "2 temps; this planner was trained with 1"),
    ({"cubes": [(1, 1), (2, 2), (10, 3)]}, "off the grid"),
    ({"last_report": "boom"}, "last_report"),
]


@pytest.mark.parametrize("change,message", BAD)
def test_a_bad_n_cube_observation_is_one_line(change, message):
    planner = _planner("set")
    planner.reset()
    with pytest.raises(ValueError, match=message) as refused:
        planner.act({**GOOD, **change})
    assert "\n" not in str(refused.value)
    assert planner.act(GOOD).action in ("Pick", "Place", "End"), "a refusal leaves the planner usable"


def test_goals_that_change_within_an_episode_are_refused():
    planner = _planner("set")
    planner.reset()
    planner.act(GOOD)
    with pytest.raises(ValueError, match="changed within the episode"):
        planner.act({**GOOD, "goals": [(3, 3), (1, 1), (2, 2)]})


def test_a_slots_planner_takes_at_most_its_slots_and_pads_fewer():
    planner = _planner("slots", slots=4)
    planner.reset()
    assert planner.act(GOOD).action in ("Pick", "Place", "End")  # three cubes in four slots
    five = {
        **GOOD,
        "cubes": [(1, 1), (2, 2), (3, 3), (4, 4), (5, 5)],
        "goals": [(2, 2), (3, 3), (4, 4), (5, 5), (1, 1)],
    }
    planner.reset()
    with pytest.raises(ValueError, match="observation has 5 cubes; this planner takes 2 to 4"):
        planner.act(five)
    wide = _planner("set", slots=4)
    wide.reset()
    assert wide.act(five).action in ("Pick", "Place", "End"), "the set network takes any count"


@pytest.mark.parametrize("kind", [SetEncoder, SlotsEncoder])
def test_an_encoders_numpy_row_equals_its_tensor_rows(kind):
    """`encode_one` (the planner's hot path, NumPy) gives `encode`'s values, for rows with empty slots, a held
    cube and every report."""
    spec = TaskSpec("permute", (2, 3, 4), "any", 2)
    enc = kind(10, slots=4, n_temps=2, failure_signal=True)
    rng = np.random.default_rng(0)
    for _ in range(200):
        state = world.sample_initial_state(spec, 10, rng)
        if rng.random() < 0.5:
            state = world.WorldState(
                10, state.cubes, state.starts, state.goals, state.temps, int(rng.integers(state.n))
            )
        row = (*state.observation(ObsLayout(4, 2)), int(rng.integers(3)))
        want = enc.encode(torch.tensor([row])).numpy()[0]
        assert np.array_equal(enc.encode_one(row), want)
