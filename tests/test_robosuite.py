"""The robosuite `SwapCubes` env and its motion primitives (headless; the Panda, and each supported robot once).

One Panda env is built per module (construction costs seconds) and every test resets it to the cells it needs;
the per-robot tests build their own.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

robosuite = pytest.importorskip("robosuite")

from src.envs.arm import motion as M  # noqa: E402
from src.envs.arm import primitives as P  # noqa: E402
from src.envs.arm.observer import SceneObserver  # noqa: E402
from src.envs.arm.scene import SwapCubes  # noqa: E402
from src.task.events import Event  # noqa: E402
from src.task.spec import TaskSpec  # noqa: E402
from src.task.world import (  # noqa: E402
    ACTIONS,
    CUBE_A,
    END,
    NONE,
    FailureModel,
    expert_action,
    neighbours,
    sample_initial_state,
)
from src.task.world import path_cell as world_path_cell  # noqa: E402
from src.task.world import place_landing as world_place_landing  # noqa: E402
from tests.helpers import needs_affinity, one_core  # noqa: E402

HEADLESS = dict(has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False)


@pytest.fixture(scope="module")
def env():
    e = robosuite.make("SwapCubes", robots="Panda", seed=0, **HEADLESS)
    yield e
    e.close()


def _settle(env, steps: int = 3) -> None:
    for _ in range(steps):
        env.step(np.zeros(env.action_dim))


def test_registered_builds_and_steps(env):
    assert "SwapCubes" in robosuite.environments.base.REGISTERED_ENVS
    assert isinstance(env, SwapCubes)
    obs = env.reset()
    for key in ("cube_a_pos", "cube_a_quat", "cube_b_pos", "cube_b_quat", "gripper_to_cube_a", "robot0_eef_pos"):
        assert key in obs
    obs, reward, done, _ = env.step(np.zeros(env.action_dim))
    assert np.all(np.isfinite(obs["cube_a_pos"])) and not done
    np.testing.assert_allclose(obs["cube_a_pos"][:2], env.cell_to_world(env.a0)[:2], atol=1e-6)


def test_grid_geometry_round_trips(env):
    g = env.grid_size
    for x in range(g):
        for y in range(g):
            p = env.cell_to_world((x, y))
            assert env.world_to_cell(p) == (x, y)
            # Anything within just under half a cell rounds back to the same cell.
            assert env.world_to_cell(p[:2] + 0.49 * env.cell_size) == (x, y)
    assert env.world_to_cell(env.cell_to_world((0, 0))[:2] - env.cell_size) is None
    assert env.world_to_cell(env.cell_to_world((g - 1, g - 1))[:2] + env.cell_size) is None
    assert env.world_to_cell([np.nan, 0.0]) is None
    # Neighbouring cubes leave a gap: cells are wider than a cube.
    assert env.cell_size > 2 * env.cube_half_size


def test_reset_draws_like_the_symbolic_world():
    e = robosuite.make("SwapCubes", robots="Panda", seed=123, **HEADLESS)
    try:
        rng = np.random.default_rng(123)
        for _ in range(3):
            e.reset()
            want = sample_initial_state(TaskSpec(), e.grid_size, rng)
            assert (e.a0, e.b0, e.temp) == (want.a0, want.b0, want.temp)
            np.testing.assert_allclose(e.cube_pose("A").pos[:2], e.cell_to_world(want.a)[:2], atol=1e-6)
            np.testing.assert_allclose(e.cube_pose("B").pos[:2], e.cell_to_world(want.b)[:2], atol=1e-6)
        assert not e.is_solved()
    finally:
        e.close()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"grid_origin": (0.0, -0.18)},  # on the table, but the far corner is 0.94 m from the base
        {"grid_origin": (-0.37, -0.18)},  # near edge 0.19 m from the base: closer than the elbow folds
        {"cell_size": 0.09},  # 0.81 m wide grid: off the table
    ],
)
def test_out_of_reach_grid_is_rejected(kwargs):
    with pytest.raises(ValueError, match=r"env\.cell_size=.*env\.grid_origin="):
        robosuite.make("SwapCubes", robots="Panda", **HEADLESS, **kwargs)


def test_encoder_reports_tipped_off_grid_and_nan(env):
    env.reset_to((2, 2), (6, 6), (0, 9))
    enc = SceneObserver(env)
    first = enc()
    assert first.failure is None
    assert first.obs == {"cube_a": (2, 2), "cube_b": (6, 6), "gripper_full": False, "temp": (0, 9)}
    assert first.cells == [(2, 2), (6, 6)] and first.held == -1

    # A on an edge (45 degrees about x), at rest: tipped.
    a_joint = env.cube_a.joints[0]
    p = env.cell_to_world((2, 2))
    quat_wxyz = [np.cos(np.pi / 8), np.sin(np.pi / 8), 0.0, 0.0]
    env.sim.data.set_joint_qpos(a_joint, np.r_[p[:2], p[2] + 0.007, quat_wxyz])
    env.sim.forward()
    assert enc().failure == "tipped:A"

    # B resting on the table but beyond the grid: off the grid.
    env.reset_to((2, 2), (6, 6), (0, 9))
    enc.reset()
    b_joint = env.cube_b.joints[0]
    off = env.cell_to_world((9, 9)) + np.array([2 * env.cell_size, 0.0, 0.0])
    env.sim.data.set_joint_qpos(b_joint, np.r_[off, 1.0, 0.0, 0.0, 0.0])
    env.sim.forward()
    out = enc()
    assert out.failure == "off_grid:B" and out.obs["cube_b"] == (6, 6)  # the last resting cell is kept

    # NaN anywhere in the state: the guard says so.
    env.sim.data.qvel[0] = np.nan
    assert M.check_health(env) == "nan_state"
    assert enc().failure == "nan_state"
    env.reset_to((2, 2), (6, 6), (0, 9))
    assert M.check_health(env) is None


def test_pick_refuses_when_full_and_place_when_empty(env):
    env.reset_to((2, 2), (6, 6), (0, 9))
    out = P.place(env, (4, 4))
    assert (out.success, out.reason, out.steps) == (False, P.GRIPPER_EMPTY, 0)
    assert P.place(env, (10, 0)).reason == P.OFF_GRID


@pytest.mark.slow
def test_scripted_expert_completes_the_swap(env):
    env.reset_to((1, 2), (7, 6), (4, 8))
    enc = SceneObserver(env)
    trace = []
    for _ in range(12):
        encoded = enc()
        assert encoded.failure is None, trace
        action, cell = expert_action(encoded.world_state(env))
        if action == END:
            break
        out = P.execute_action(env, action, cell)
        trace.append((action, cell, out.reason, out.steps))
        assert out.success, trace
    assert [a for a, *_ in trace] == [0, 2, 1, 2, 0, 2]  # PickA Place PickB Place PickA Place
    assert env.is_solved()
    assert env.reward() == pytest.approx(1.0)
    final = enc()
    assert final.obs["cube_a"] == env.b0 and final.obs["cube_b"] == env.a0 and not final.obs["gripper_full"]


# Corners, edge midpoints and the centre; each is picked from with the other cube on an 8-neighbour (so the
# fingers must stay clear of it) and then placed onto the next cell in the list.
REACH_CELLS = [(0, 0), (4, 0), (9, 0), (9, 5), (9, 9), (5, 9), (0, 9), (0, 4), (5, 4)]


def _pick_with_neighbour_then_place(env, cell, rng, dest) -> None:
    """Pick A from ``cell`` with B on a random 8-neighbour (B must not move), then place A on ``dest``."""
    nbrs = neighbours(cell, env.grid_size)
    other = nbrs[int(rng.integers(len(nbrs)))]
    if dest == other:  # keep the destination free
        dest = cell
    temp = next(c for c in [(2, 7), (7, 2), (3, 3)] if c not in (cell, other))
    env.reset_to(cell, other, temp)
    _settle(env)
    other_start = env.cube_pose("B").pos.copy()

    picked = P.pick(env, "A")
    assert picked.success, (cell, picked)
    assert np.linalg.norm(env.cube_pose("B").pos - other_start) < 0.002, f"pick at {cell} bumped B at {other}"

    placed = P.place(env, dest)
    assert placed.success and placed.cell == dest, (dest, placed)
    assert np.linalg.norm(env.cube_pose("A").pos[:2] - env.cell_to_world(dest)[:2]) < 0.01


@pytest.mark.slow
def test_pick_and_place_reach_corners_and_edges(env):
    rng = np.random.default_rng(7)
    for i, cell in enumerate(REACH_CELLS):
        _pick_with_neighbour_then_place(env, cell, rng, REACH_CELLS[(i + 1) % len(REACH_CELLS)])


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("SWAP_FULL_GRID"), reason="all 100 cells take ~3 min; set SWAP_FULL_GRID=1")
@pytest.mark.parametrize("rows", [(0, 1), (2, 3), (4, 5), (6, 7), (8, 9)], ids=lambda r: f"x{r[0]}-{r[-1]}")
def test_pick_and_place_reach_full_grid(env, rows):
    # Two rows of the board per test, so that test workers share the 3 minutes.
    assert env.grid_size == 10
    rng = np.random.default_rng(11 + rows[0])
    for x in rows:
        for y in range(env.grid_size):
            _pick_with_neighbour_then_place(env, (x, y), rng, (x, y))


def test_cubes_moved_together_are_computed_once_and_never_inside_each_other(env, monkeypatch):
    """A is put where B rests, and B elsewhere, in one move: the scene is computed once, with the cubes apart. (Put
    down one at a time, A inside B aborted MuJoCo's box-box collision in 10 of 2,000 tries: docs/perception.md.)"""
    env.reset_to((4, 4), (6, 6), (0, 9))
    _settle(env)
    apart = []

    def record_centre_distance():
        a, b = (env.sim.data.get_joint_qpos(env.cube_object(c).joints[0])[:3] for c in ("A", "B"))
        apart.append(float(np.linalg.norm(a - b)))

    forward = env.sim.forward
    monkeypatch.setattr(env.sim, "forward", lambda: (record_centre_distance(), forward()))
    env.move_cubes({"A": ((6, 6), (0.003, -0.002), 30.0), "B": ((2, 2), (0.0, 0.0), 0.0)})
    monkeypatch.undo()
    assert len(apart) == 1 and apart[0] > 4 * env.cube_half_size, apart
    assert env.world_to_cell(env.cube_pose("A").pos) == (6, 6) and env.world_to_cell(env.cube_pose("B").pos) == (2, 2)


def test_a_grasp_turn_towards_the_wrists_stop_is_flipped_half_a_turn(env):
    env.reset_to((2, 2), (6, 6), (0, 9))
    model, data = env.sim.model, env.sim.data
    drv = M.Driver(env, 10)
    joint = drv.controller.joint_index[-1]
    lo, hi = model.jnt_range[joint]
    axis = M.closing_axis_local(env, drv)

    def grasp_turn(q_last: float, wanted: float) -> float:
        """The world-z turn `grip_orientation` chooses for a cube whose faces sit ``wanted`` from the fingers."""
        data.qpos[model.jnt_qposadr[joint]] = q_last
        env.sim.forward()
        d = M.Driver(env, 10)
        env.home_eef_rot = M._top_down(d.eef_rot)  # the reset heading: no turn from it is preferred
        start = M.heading(env.home_eef_rot, axis)
        rot = M.grip_orientation(env, d, start + wanted, np.zeros(2), None)
        return M._wrap_pi(M.heading(rot, axis) - start), d

    towards_stop = 0.3 * np.sign(data.xaxis[joint][2])  # a world-z turn that raises the last joint's angle
    turn, d = grasp_turn(0.0, towards_stop)
    assert turn == pytest.approx(towards_stop, abs=1e-6)  # mid-range: the smallest turn
    assert M.wrist_margin_after(env, d, 0.0) == pytest.approx(min(-lo, hi))
    turn, d = grasp_turn(hi - 0.1, towards_stop)
    assert M.wrist_margin_after(env, d, 0.0) == pytest.approx(0.1, abs=1e-6)
    assert M.wrist_margin_after(env, d, towards_stop) < 0  # the smallest turn would pass the stop
    assert turn == pytest.approx(M._wrap_pi(towards_stop + np.pi), abs=1e-6)  # the same faces, half a turn round
    assert M.wrist_margin_after(env, d, turn) > M.WRIST_LIMIT_MARGIN


def test_baxter_grid_table_and_delta_frame():
    """Baxter's grid lies beyond its right shoulder on a wider table, and a correction along world x moves its
    gripper along world x: its arm mounts are turned 45 degrees about z, and the driver's deltas follow them."""
    from src.envs.arm.env import build_scene
    from src.envs.arm.scene import GRID_CENTRE_FROM_BASE, TABLE_SIZE

    scene = build_scene("Baxter", 10, 0.04)
    try:
        assert scene.table_full_size == TABLE_SIZE["Baxter"]
        centre = scene.grid_origin + scene.cell_size * (scene.grid_size - 1) / 2
        assert np.allclose(centre - np.asarray(scene.robots[0].base_pos)[:2], GRID_CENTRE_FROM_BASE["Baxter"])
        drv = M.Driver(scene, 100)
        start = drv.eef_pos
        drv.sp_pos = start + np.array([0.03, 0.0, 0.0])
        for _ in range(10):
            drv.step()
        moved = drv.eef_pos - start
        assert moved[0] > 0.015 and abs(moved[1]) < 0.3 * moved[0], moved
    finally:
        scene.close()


@pytest.mark.slow
def test_injected_slip_is_observed(env):
    env.reset_to((3, 3), (6, 6), (0, 9))
    enc = SceneObserver(env)
    out = P.pick(env, "A", failure_p=1.0, rng=np.random.default_rng(0))
    assert (out.success, out.reason, out.injected) == (False, "pick_slip", Event.PICK_SLIP)
    seen = enc()
    assert seen.failure is None
    assert seen.obs["gripper_full"] is False and seen.held == NONE
    assert seen.obs["cube_a"] == (3, 3)  # dropped back from ~2 cm onto its cell
    # The expert's recovery (pick again) works from there.
    assert P.pick(env, "A").success


@pytest.mark.slow
def test_injected_misplace_is_observed(env):
    env.reset_to((3, 3), (6, 6), (0, 9))
    enc = SceneObserver(env)
    assert P.pick(env, "A").success
    assert enc().held == CUBE_A
    target = (5, 2)
    out = P.place(env, target, failures=FailureModel(0.0, 1.0, 0.0), rng=np.random.default_rng(0))
    assert (out.success, out.reason, out.injected) == (False, "misplace", Event.MISPLACE)
    seen = enc()
    assert seen.failure is None and not seen.obs["gripper_full"]
    assert seen.obs["cube_a"] != target
    assert seen.obs["cube_a"] in neighbours(target, env.grid_size)
    assert seen.obs["cube_a"] not in env.world_state.key_cells() | {(6, 6)}
    assert seen.obs["cube_a"] == out.cell


@pytest.mark.slow
def test_unreachable_target_fails_within_budget(env):
    env.reset_to((4, 4), (6, 6), (0, 9))
    assert P.pick(env, "A").success
    budget = 200
    out = P.place_at(env, np.array([1.6, 0.0, 0.9]), max_steps=budget)  # ~2.2 m from the base
    assert not out.success and out.reason.startswith(M.UNREACHED)
    assert 0 < out.steps <= budget
    # A budget too small for any pick ends the primitive with BUDGET, not a hang.
    env.reset_to((4, 4), (6, 6), (0, 9))
    out = P.pick(env, "A", max_steps=10)
    assert (out.success, out.reason, out.steps) == (False, M.BUDGET, 10)


@pytest.fixture(scope="module")
def arm_env():
    from src.envs.arm.env import ArmEnv

    e = ArmEnv(robot="Panda", grid_size=10)
    yield e
    e.close()


@pytest.mark.slow
@needs_affinity
def test_arm_workers_null_are_the_cores_this_process_may_use(arm_env, tmp_path):
    """``eval.workers: null`` on the arm is one worker per core the process may run on (its CPU affinity), not per
    core of the machine: on one allowed core the episodes run here, with no pool (the calling thread's affinity is
    narrowed for the check, then put back)."""
    from omegaconf import OmegaConf

    from src.evaluation.run import episode_pool

    cfg = OmegaConf.create({"eval": {"workers": None}})
    with one_core():
        assert episode_pool(cfg, arm_env, {}, tmp_path) is None


@pytest.mark.slow
def test_arm_env_follows_the_grid_contract(arm_env):
    """The same layout as the grid world for a seed, and injected failures reported as the grid reports them."""
    from src.envs.grid import GridWorld
    from src.task.decision import Decision
    from src.task.observation import REPORT_LABELS, validate_observation

    grid = GridWorld(10)
    for seed in ([4, 0], [4, 1]):
        assert arm_env.reset(seed=seed) == grid.reset(seed=seed)
        assert arm_env.state == grid.state
    arm_env.failures = FailureModel(1.0, 1.0, 0.0)
    obs = arm_env.reset(seed=[4, 2])
    obs, info = arm_env.step(Decision("PickA"))
    assert (info.event, info.abort, obs["gripper_full"]) == (Event.PICK_SLIP, None, False)
    assert info.extras["primitive"] == "pick" and info.extras["wall_s"] > 0
    assert obs["last_report"] == "pick_slip"  # the executor's report, for encoding.failure_signal
    arm_env.failures = FailureModel(0.0, 1.0, 0.0)
    obs, info = arm_env.step(Decision("PickA"))
    assert info.event == Event.OK and obs["gripper_full"] is True and obs["last_report"] == "ok"
    target = arm_env.state.temp
    obs, info = arm_env.step(Decision("Place", *target))
    assert info.event == Event.MISPLACE and obs["cube_a"] in neighbours(target, 10)
    assert obs["last_report"] == "misplace"
    obs, info = arm_env.step(Decision("Place", 0, 0))
    assert info.event == Event.INVALID and obs["last_report"] == "ok"  # nothing held, nothing changed
    # A planner trained with the signal reads the arm's observation: 7 integers and the report's code.
    assert validate_observation(obs, 10, with_report=True)[7] == REPORT_LABELS.index("ok")
    _, info = arm_env.step(Decision("End"))
    assert info.done and not info.success
    # A disturbance moves a resting cube to another free cell, and the observation sees it there.
    arm_env.failures = FailureModel(0.0, 0.0, 1.0)
    before = arm_env.reset(seed=[4, 3])
    obs, info = arm_env.step(Decision("Place", 0, 0))  # invalid (nothing held), then the disturbance
    assert info.disturbed and info.abort is None
    moved = [k for k in ("cube_a", "cube_b") if obs[k] != before[k]]
    assert len(moved) == 1 and obs[moved[0]] not in arm_env.state.key_cells()


@pytest.mark.slow
def test_arm_env_executes_the_widened_failures_where_the_world_draws_them(arm_env):
    """A drop on the way, and a misplace two cells away onto the first free cell (misplace_same_cell), run by the
    arm: the cube rests where `world.place_landing` put it, and the report says it landed elsewhere."""
    from src.task.decision import Decision

    arm_env.failures = FailureModel(0.0, 0.0, 0.0, carry_drop_p=1.0)
    arm_env.reset(seed=[4, 5])
    arm_env.step(Decision("PickA"))
    source, temp = arm_env.state.a, arm_env.state.temp
    obs, info = arm_env.step(Decision("Place", *temp))
    assert (info.event, obs["last_report"], obs["gripper_full"]) == (Event.CARRY_DROP, "misplace", False)
    path = {world_path_cell(source, temp, t) for t in np.linspace(0, 0.999, 200)}
    assert (
        obs["cube_a"] != temp
        and min(max(abs(obs["cube_a"][0] - q[0]), abs(obs["cube_a"][1] - q[1])) for q in path) <= 1
    )

    arm_env.failures = FailureModel(0.0, 1.0, 0.0, misplace_radius=2, misplace_same_cell=True)
    arm_env.step(Decision("PickA"))
    state = arm_env.state
    expected, event = world_place_landing(state, temp, np.random.default_rng(0), arm_env.failures)
    obs, info = arm_env.step(Decision("Place", *temp))
    assert info.event == event == Event.MISPLACE and obs["cube_a"] == expected
    assert max(abs(expected[0] - temp[0]), abs(expected[1] - temp[1])) <= 2


@pytest.mark.slow
def test_arm_env_moves_a_cube_off_its_goal_with_goal_disturbances(arm_env):
    """disturb_goal_p on the arm: the moment B rests on its goal (A's start), a person moves it off, and the
    observation sees it on a free cell that is no key cell."""
    from src.task.decision import Decision

    arm_env.failures = FailureModel(0.0, 0.0, 0.0, disturb_goal_p=1.0)
    arm_env.reset(seed=[4, 6])
    for _ in range(3):  # PickA, Place on TEMP, PickB: no cube on its goal yet, nothing moves
        action, cell = expert_action(arm_env.state)
        _, info = arm_env.step(Decision(ACTIONS[action], *(cell or ())))
        assert info.event == Event.OK and not info.disturbed
    a0 = arm_env.state.a0
    obs, info = arm_env.step(Decision("Place", *a0))
    assert info.event == Event.OK and info.disturbed and info.abort is None
    assert obs["cube_b"] != a0 and obs["cube_b"] not in arm_env.state.key_cells() and not obs["gripper_full"]


SWAPPING_ROBOTS = ["Panda", "UR5e", "Kinova3", "Sawyer", "Baxter"]  # docs/arm.md: IIWA and Jaco do not yet


@pytest.mark.slow
@pytest.mark.parametrize("robot", SWAPPING_ROBOTS)
def test_each_supported_robot_picks_a_corner_and_places_on_the_opposite_one(robot):
    from src.envs.arm.env import build_scene

    scene = build_scene(robot, 10, 0.04)
    try:
        scene.reset_to((0, 0), (0, 3), (5, 5))
        picked = P.pick(scene, "A")
        assert picked.success, (robot, picked)
        placed = P.place(scene, (9, 9))
        assert placed.success and placed.cell == (9, 9), (robot, placed)
    finally:
        scene.close()


def test_an_unknown_robot_is_refused_before_anything_runs():
    from src.envs.arm.env import build_scene
    from src.envs.base import EnvConfigError

    with pytest.raises(
        EnvConfigError,
        match=r"env\.robot='NoSuchRobot' is not a robosuite robot; the supported "
        r"robots: Panda, Baxter, UR5e, Kinova3, Sawyer \(robosuite also builds .*IIWA, Jaco",
    ):
        build_scene("NoSuchRobot", 10, 0.04)


def test_the_render_device_reaches_robosuite_and_a_bad_one_is_refused():
    """env.render_device: the GPU index robosuite renders offscreen frames on (no renderer is made here, so this
    runs on a machine without a GPU); not an index: refused before anything is simulated."""
    from src.envs.arm.env import build_scene
    from src.envs.base import EnvConfigError

    scene = build_scene("Panda", 10, 0.04, render_device=1)
    try:
        assert scene.render_gpu_device_id == 1
    finally:
        scene.close()
    with pytest.raises(EnvConfigError, match=r"env\.render_device=-2 is not allowed; give a GPU index >= 0"):
        build_scene("Panda", 10, 0.04, render_device=-2)


@pytest.mark.slow
def test_baxter_recovers_an_injected_slip_and_misplace_as_the_expert_directs():
    """The paper's robot: each injected failure shows in the planner's observation, and the expert's next
    action, taken from that observation, undoes it (pick again after a slip; pick from the wrong cell after a
    misplace, then place where it was meant to go)."""
    from src.envs.arm.env import build_scene

    scene = build_scene("Baxter", 10, 0.04)
    try:
        scene.reset_to((3, 3), (6, 6), (0, 9))
        enc = SceneObserver(scene)
        out = P.pick(scene, "A", failure_p=1.0, rng=np.random.default_rng(0))
        assert (out.success, out.injected) == (False, Event.PICK_SLIP), out
        seen = enc()
        assert seen.failure is None and seen.obs["gripper_full"] is False and seen.obs["cube_a"] == (3, 3)
        action, cell = expert_action(seen.world_state(scene))
        assert P.execute_action(scene, action, cell).success  # PickA again
        assert enc().held == CUBE_A

        action, target = expert_action(enc().world_state(scene))  # Place A on TEMP
        assert target == (0, 9)
        always_misplace = FailureModel(0.0, 1.0, 0.0)
        out = P.execute_action(scene, action, target, failures=always_misplace, rng=np.random.default_rng(0))
        assert (out.success, out.injected) == (False, Event.MISPLACE), out
        seen = enc()
        assert seen.failure is None and not seen.obs["gripper_full"]
        assert seen.obs["cube_a"] in neighbours(target, scene.grid_size) and seen.obs["cube_a"] == out.cell
        for _ in range(2):  # PickA from where it landed, then Place on TEMP
            action, cell = expert_action(enc().world_state(scene))
            assert P.execute_action(scene, action, cell).success, (action, cell)
        final = enc()
        assert final.obs["cube_a"] == (0, 9) and not final.obs["gripper_full"]
    finally:
        scene.close()
