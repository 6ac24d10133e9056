"""Motion primitives for `SwapCubes`: pick and place, each under a step budget, with failures injected on request.

pick: up to transit height, over the cube, down to 6 cm above it, down to grasp, close, lift.
place: up, over the target (turning the held cube square to the grid), down to 6 cm, down to release, open,
retreat. The wrist yaw is chosen so the fingers close across the direction to the nearest other cube.

Every primitive returns a `PrimitiveOutcome`; none can loop forever. Success is read from the simulator
(robosuite's grasp check for picks, the cube's resting cell for places), never assumed. Injected failures
mirror `src.task.world.apply_action`: a pick *slips* (the gripper opens just after lift-off and the cube drops
back onto its cell); a place *misplaces* or *drops the cube on the way*, the target moving to the cell
`world.place_landing` draws (by default a free 8-neighbour that is not a key cell).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from src.envs.arm.motion import (
    APPROACH_HEIGHT,
    DESCENT_SPEED,
    PICK_BUDGET_S,
    PLACE_BUDGET_S,
    PLACE_CLEARANCE,
    SAFE_HEIGHT,
    SLIP_HEIGHT,
    Abort,
    Driver,
    closing_axis_local,
    grip_orientation,
    heading,
)
from src.envs.arm.scene import TILT_TOL_DEG, SwapCubes, tilt_deg, yaw_of
from src.task.events import Event
from src.task.world import END, NONE, PLACE, Cell, FailureModel, WorldState, picked_cube, place_landing

# Why a primitive failed physically (stable strings so callers can count them); injected failures are `Event`s.
OK = "ok"
NOT_GRASPED = "not_grasped"
DROPPED = "dropped"
GRIPPER_FULL = "gripper_full"
GRIPPER_EMPTY = "gripper_empty"
OFF_GRID = "off_grid"
TIPPED = "tipped"
NOT_ON_TABLE = "not_on_table"
WRONG_CELL = "wrong_cell"
NO_SUCH_CUBE = "no_such_cube"
# Decisions the state does not allow: the world calls them `Event.INVALID`.
PRECONDITION_FAILURES = (GRIPPER_FULL, GRIPPER_EMPTY, OFF_GRID, NO_SUCH_CUBE)


@dataclass(frozen=True)
class PrimitiveOutcome:
    """What a primitive did. ``success`` is read from the simulator; ``reason`` is `OK` or why not.

    ``injected`` is the injected failure (`Event.PICK_SLIP`/`MISPLACE`/`CARRY_DROP`) when one was applied, and then
    ``reason`` is its label; ``cell`` is where the cube came to rest (place) or the cell it was picked from
    (pick), when known.
    """

    success: bool
    reason: str
    steps: int
    injected: Event | None = None
    cell: Cell | None = None


def _nearest_other(env: SwapCubes, cube: int, xy) -> np.ndarray | None:
    """The position of the cube other than ``cube`` nearest to ``xy`` (None with one cube)."""
    others = [env.cube_pose(i).pos for i in range(len(env.cube_objects)) if i != cube]
    if not others:
        return None
    return min(others, key=lambda pos: float(np.linalg.norm(pos[:2] - np.asarray(xy)[:2])))


def _budget(env: SwapCubes, max_steps: int | None, seconds: float) -> int:
    return int(max_steps) if max_steps is not None else int(seconds * env.control_freq)


def _draw(rng: np.random.Generator | None, p: float) -> bool:
    """One Bernoulli(p) draw; like `world.apply_action`, a draw is consumed whenever an rng is given."""
    if rng is None:
        return False
    return bool(rng.random() < p)


def held_cube(env: SwapCubes) -> int:
    """The held cube's index (the swap's `CUBE_A`, `CUBE_B`) or `NONE`, by robosuite's grasp check."""
    for i in range(len(env.cube_objects)):
        if env.is_grasping(i):
            return i
    return NONE


def pick(
    env: SwapCubes,
    cube,
    *,
    failure_p: float = 0.0,
    rng: np.random.Generator | None = None,
    max_steps: int | None = None,
) -> PrimitiveOutcome:
    """Pick ``cube`` (its label, its index or its BoxObject) top-down and lift it to transit height.

    Waypoints: up to transit height, over the cube, descend, close, lift. The gripper's yaw is aligned with
    the cube's faces first. With probability ``failure_p`` (drawn from ``rng``) the pick slips: the gripper
    opens at `SLIP_HEIGHT` during the lift and the cube drops back; the outcome is then ``(False, "pick_slip")``.
    """
    label = env.cube_index(cube)
    everyone = tuple(range(len(env.cube_objects)))
    drv = Driver(env, _budget(env, max_steps, PICK_BUDGET_S))
    if held_cube(env) != NONE:
        return PrimitiveOutcome(False, GRIPPER_FULL, 0)
    slip = _draw(rng, failure_p)
    start_cell = env.world_to_cell(env.cube_pose(label).pos)
    table_z = env.table_top_z
    try:
        pose = env.cube_pose(label)
        other = _nearest_other(env, label, pose.pos)
        rot = grip_orientation(env, drv, yaw_of(pose.quat), pose.pos, other)
        drv.grip = -1.0
        if drv.eef_pos[2] < table_z + SAFE_HEIGHT - 0.02:  # never sweep sideways at cube height
            drv.move(np.r_[drv.sp_pos[:2], table_z + SAFE_HEIGHT], drv.sp_rot, tol="transit", name="up")
        drv.move(np.r_[pose.pos[:2], table_z + SAFE_HEIGHT], rot, tol="transit", name="over")
        drv.move(np.r_[pose.pos[:2], table_z + APPROACH_HEIGHT], rot, tol="approach", name="above")
        pose = env.cube_pose(label)  # re-read: the cube may have been nudged
        drv.move(pose.pos, rot, tol="precise", name="grasp", speed=DESCENT_SPEED)
        drv.actuate(+1.0)
        if slip:
            drv.move(np.r_[drv.sp_pos[:2], table_z + SLIP_HEIGHT], rot, tol="transit", name="lift")
            drv.actuate(-1.0)
            drv.move(np.r_[drv.sp_pos[:2], table_z + SAFE_HEIGHT], rot, tol="transit", name="retreat")
            drv.wait_for_rest(everyone)
            return PrimitiveOutcome(False, Event.PICK_SLIP.label, drv.steps, injected=Event.PICK_SLIP, cell=start_cell)
        drv.move(np.r_[drv.sp_pos[:2], table_z + SAFE_HEIGHT], rot, tol="transit", name="lift")
        for _ in range(3):  # a few steps at the top so that a marginal grasp shows itself before we report
            drv.step()
    except Abort as abort:
        return PrimitiveOutcome(False, abort.reason, drv.steps, cell=start_cell)
    lifted = env.cube_pose(label).pos[2] > table_z + env.cube_half_size + 0.03
    if env.is_grasping(label) and lifted:
        return PrimitiveOutcome(True, OK, drv.steps, cell=start_cell)
    return PrimitiveOutcome(False, NOT_GRASPED if not lifted else DROPPED, drv.steps, cell=start_cell)


def place(
    env: SwapCubes,
    cell: Cell,
    *,
    failures: FailureModel | None = None,
    rng: np.random.Generator | None = None,
    state: WorldState | None = None,
    max_steps: int | None = None,
) -> PrimitiveOutcome:
    """Place the held cube on ``cell``: over the target at transit height, descend, open, retreat.

    With ``failures`` and ``rng``, the target may move as `world.place_landing` draws it in ``state`` (the
    observed state, the held cube at the cell it was picked from; None reads the cubes' cells from the scene):
    a misplace or a drop on the way. The outcome is then ``(False, "misplace" or "carry_drop")`` with the cell
    the cube actually rests on.
    """
    cell = (int(cell[0]), int(cell[1]))
    if not (0 <= cell[0] < env.grid_size and 0 <= cell[1] < env.grid_size):
        return PrimitiveOutcome(False, OFF_GRID, 0)
    held = held_cube(env)
    if held == NONE:
        return PrimitiveOutcome(False, GRIPPER_EMPTY, 0)
    others = [i for i in range(len(env.cube_objects)) if i != held]
    cells = {i: env.world_to_cell(env.cube_pose(i).pos) for i in others}
    target, injected = cell, None
    if failures is not None and rng is not None and None not in cells.values() and cell not in cells.values():
        if state is None:
            ws = env.world_state
            cubes = [env.world_to_cell(env.cube_pose(i).pos) or cell for i in range(len(env.cube_objects))]
            state = WorldState(env.grid_size, tuple(cubes), ws.starts, ws.goals, ws.temps)
        # The held cube at the cell it was picked from, the others where they rest now.
        state = replace(state, cubes=tuple(cells.get(i, c) for i, c in enumerate(state.cubes)), held=held)
        target, event = place_landing(state, cell, rng, failures)
        injected = None if event == Event.OK else event
    return _place_held(env, held, env.cell_to_world(target)[:2], target, injected, max_steps)


def place_at(env: SwapCubes, world_pos, *, max_steps: int | None = None) -> PrimitiveOutcome:
    """Place the held cube with its centre at world ``xy`` (z is ignored: it goes onto the table).

    The low-level half of `place`, usable with any world point (an unreachable one fails within budget).
    """
    held = held_cube(env)
    if held == NONE:
        return PrimitiveOutcome(False, GRIPPER_EMPTY, 0)
    target_xy = np.asarray(world_pos, dtype=float)[:2]
    return _place_held(env, held, target_xy, env.world_to_cell(target_xy), None, max_steps)


def _place_held(
    env: SwapCubes, label: int, target_xy: np.ndarray, expect: Cell | None, injected: Event | None, max_steps
) -> PrimitiveOutcome:
    """Carry cube ``label`` (held, its index) to ``target_xy`` and release it; ``expect`` is the cell it should land
    on."""
    drv = Driver(env, _budget(env, max_steps, PLACE_BUDGET_S))
    drv.grip = +1.0
    table_z = env.table_top_z
    try:
        # Square the held cube to the grid on the way: turning the gripper by -yaw (plus any quarter turn, the
        # cube is symmetric) does it, and `grip_orientation` picks the quarter turn that keeps the fingers
        # clear of the nearest other cube at the target.
        held_pose = env.cube_pose(label)
        face_yaw = heading(drv.eef_rot, closing_axis_local(env, drv)) - yaw_of(held_pose.quat)
        other = _nearest_other(env, label, target_xy)
        rot = grip_orientation(env, drv, face_yaw, target_xy, other)
        if drv.eef_pos[2] < table_z + SAFE_HEIGHT - 0.02:
            drv.move(np.r_[drv.sp_pos[:2], table_z + SAFE_HEIGHT], drv.sp_rot, tol="transit", name="up")
        # The cube may sit off-centre in the fingers: carry that offset (turned with the wrist) so that the
        # *cube* lands on the target, and re-measure it once the arm has settled above the target.
        turn = rot @ drv.eef_rot.T
        offset = turn @ (env.cube_pose(label).pos - drv.eef_pos)
        drv.move(np.r_[target_xy - offset[:2], table_z + SAFE_HEIGHT], rot, tol="transit", name="over")
        drv.move(np.r_[target_xy - offset[:2], table_z + APPROACH_HEIGHT], rot, tol="approach", name="above")
        offset = env.cube_pose(label).pos - drv.eef_pos
        release_z = table_z + env.cube_half_size + PLACE_CLEARANCE - offset[2]
        drv.move(np.r_[target_xy - offset[:2], release_z], rot, tol="precise", name="descend", speed=DESCENT_SPEED)
        drv.actuate(-1.0)
        drv.move(np.r_[drv.sp_pos[:2], table_z + SAFE_HEIGHT], rot, tol="transit", name="retreat")
        drv.wait_for_rest((label,))
    except Abort as abort:
        return PrimitiveOutcome(False, abort.reason, drv.steps, injected=injected)
    pose = env.cube_pose(label)
    landed = env.world_to_cell(pose.pos)
    if env.is_grasping(label):
        reason = GRIPPER_FULL  # the cube stuck to the fingers
    elif landed is None:
        reason = OFF_GRID
    elif tilt_deg(pose.quat) > TILT_TOL_DEG:
        reason = TIPPED
    elif abs(pose.pos[2] - (table_z + env.cube_half_size)) > 0.01:
        reason = NOT_ON_TABLE
    elif injected is not None:
        reason = injected.label
    elif landed != expect:
        reason = WRONG_CELL
    else:
        reason = OK
    return PrimitiveOutcome(reason == OK, reason, drv.steps, injected=injected, cell=landed)


# Where `retract` takes the gripper, from the board's centre: towards the robot's base and high, which clears the
# perception camera's view of the board on the Panda and Baxter (docs/perception.md).
RETRACT_FROM_BOARD = (-0.20, 0.0, 0.40)
RETRACT_BUDGET_S = 6.0  # a stalled retract ends early (`Driver.move`): the camera then looks again


def retract(env: SwapCubes, *, holding: bool = False, max_steps: int | None = None) -> PrimitiveOutcome:
    """Lift the gripper to transit height, then take it to `RETRACT_FROM_BOARD`, out of the camera's view. A held
    cube stays held (``holding``: the gripper stays closed). An arm that cannot get all the way there stops where it
    stalled (the outcome says ``unreached``); the caller looks again from there."""
    drv = Driver(env, _budget(env, max_steps, RETRACT_BUDGET_S))
    drv.grip = +1.0 if holding else -1.0
    table_z = env.table_top_z
    centre = env.board_centre
    try:
        if drv.eef_pos[2] < table_z + SAFE_HEIGHT - 0.02:
            drv.move(np.r_[drv.sp_pos[:2], table_z + SAFE_HEIGHT], drv.sp_rot, tol="transit", name="up")
        dx, dy, dz = RETRACT_FROM_BOARD
        drv.move(np.r_[centre + [dx, dy], table_z + dz], drv.sp_rot, tol="transit", name="retract")
    except Abort as abort:
        return PrimitiveOutcome(False, abort.reason, drv.steps)
    return PrimitiveOutcome(True, OK, drv.steps)


def finger_width(env: SwapCubes) -> float:
    """The distance between the gripper's finger pads (m): the forward kinematics of its joints, what a real
    gripper's encoders give."""
    gripper = env.robots[0].gripper[env.robots[0].arms[0]]
    pads = [gripper.important_geoms[side][0] for side in ("left_fingerpad", "right_fingerpad")]
    left, right = (env.sim.data.geom_xpos[env.sim.model.geom_name2id(g)] for g in pads)
    return float(np.linalg.norm(left - right))


# Finger widths that mean a cube is between the fingers, as multiples of its size: measured 1.2 (Panda) and 1.15
# (Baxter) holding; closed on nothing 0.34 and 0.71; open 1.6 or more (docs/perception.md).
HOLDING_WIDTH = (0.85, 1.4)


def gripper_holds_something(env: SwapCubes) -> bool:
    lo, hi = HOLDING_WIDTH
    return lo * 2 * env.cube_half_size <= finger_width(env) <= hi * 2 * env.cube_half_size


def execute_action(
    env: SwapCubes,
    action: int,
    place_cell: Cell | None = None,
    *,
    failures: FailureModel | None = None,
    rng: np.random.Generator | None = None,
    state: WorldState | None = None,
) -> PrimitiveOutcome:
    """Run a planner decision (`src.task.world` action ids) as a primitive. End is a no-op success.

    Picks slip with ``failures.pick_fail_p``; places misplace or drop the cube as `place` draws them in the
    observed ``state``, from ``rng``; with no ``failures`` nothing is injected.
    """
    pick_p = failures.pick_fail_p if failures is not None else 0.0
    if action == PLACE:
        if place_cell is None:
            return PrimitiveOutcome(False, OFF_GRID, 0)
        return place(env, place_cell, failures=failures, rng=rng, state=state)
    if action == END:
        return PrimitiveOutcome(True, OK, 0)
    if not isinstance(action, int | np.integer) or action < 0:
        raise ValueError(f"action must be an action id >= 0, got {action!r}")
    cube = int(picked_cube(action))
    if cube >= len(env.cube_objects):  # a cube the task does not have: nothing to do, as the world says
        return PrimitiveOutcome(False, NO_SUCH_CUBE, 0)
    return pick(env, cube, failure_p=pick_p, rng=rng)
