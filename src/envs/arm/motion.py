"""Moving the arm: a setpoint-following driver over robosuite's OSC_POSE controller, and gripper orientations.

`Driver` steps the env along end-effector waypoints under a step budget, checking the simulation's health
every step; the primitives (`src.envs.arm.primitives`) are sequences of its moves. OSC_POSE (the arm part of
robosuite 1.5's ``BASIC`` composite controller) takes *delta* actions in the frame of the arm's mount (its
``origin_ori``; the robot base's orientation except on Baxter and the IIWA), scaled by the
controller's ``output_max`` and added to the current end-effector pose; each step sends
``clip((setpoint - pose) / output_max, -1, 1)``, which makes the OSC goal the setpoint itself.
Why each constant has its value: docs/arm.md.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from src.envs.arm.scene import SwapCubes

# Reasons a move or the simulation fails (stable strings so callers can count them).
UNREACHED = "unreached"  # a waypoint was not reached (stalled or out of its phase budget)
BUDGET = "budget"  # the primitive's total step budget ran out
NAN_STATE = "nan_state"
OFF_TABLE = "off_table"
EPISODE_DONE = "episode_done"

# Heights are of the controller's end-effector site (the grip site between the fingertips) above the table top.
SAFE_HEIGHT = 0.10  # transit height: a held 3 cm cube clears the other cube by > 5 cm
APPROACH_HEIGHT = 0.06  # where a descent starts
SLIP_HEIGHT = 0.035  # an injected slip opens the gripper here during the lift, so the cube drops ~2 cm
PLACE_CLEARANCE = 0.004  # the held cube's bottom is released this far above the table

# Default budgets, in seconds of simulated time (converted with the env's control_freq).
PICK_BUDGET_S = 12.0
PLACE_BUDGET_S = 14.0
PHASE_BUDGET_S = 4.0  # one waypoint
STALL_S = 1.0  # a far-off waypoint whose error has not shrunk by 1 mm for this long is declared unreachable

# Waypoint tolerances: position (m), orientation (rad), and whether the arm must also have slowed down.
TOLERANCES = {
    "precise": (0.004, np.radians(3.0), True),
    "approach": (0.008, np.radians(4.0), False),
    "transit": (0.012, np.radians(8.0), False),
}
SETTLE_VEL = 0.02  # m/s of the end effector at a precise waypoint
STALL_MIN_ERR = 0.015  # m: closer than this a waypoint never stalls out early (see `Driver.move`)
STALL_MIN_ANGLE = np.radians(8.0)
TRANSIT_SPEED = 0.3  # m/s of the setpoint
DESCENT_SPEED = 0.15  # m/s for the last few centimetres to a grasp or release
TURN_SPEED = 1.5  # rad/s of the setpoint
ORI_WEIGHT = 0.05  # m per rad: how stall detection trades orientation progress against position progress
WRIST_LIMIT_MARGIN = 0.25  # rad: a grasp turn that would bring the last joint closer to its stop is flipped


class Abort(Exception):
    """Raised inside a primitive to end it early with a reason."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def check_health(env: SwapCubes) -> str | None:
    """The reason the simulation is unusable, or None: NaN/inf state, or a cube off the table."""
    data = env.sim.data
    if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
        return NAN_STATE
    half = np.asarray(env.table_full_size[:2]) / 2
    for label in ("A", "B"):
        p = env.cube_pose(label).pos
        rel = np.abs(p[:2] - env.table_offset[:2])
        # Below the table top by more than a cube: it fell off (or through). Half a metre beyond the table's
        # edge: flung, caught before it lands. (A held cube may pass over the edge; that is not a failure yet.)
        if p[2] < env.table_top_z - 2 * env.cube_half_size or np.any(rel > half + 0.5):
            return f"{OFF_TABLE}:{label}"
    return None


class Driver:
    """Steps the env along end-effector waypoints under a step budget, checking health every step.

    The arm is commanded towards a *setpoint* that slides to each waypoint at a bounded speed (`TRANSIT_SPEED`,
    `TURN_SPEED`), not towards the waypoint itself: feeding OSC a 5 cm / 0.5 rad jump every step (the delta
    limit) excites a ~1 Hz sway of the whole Panda that takes seconds to die out, while a sliding setpoint
    arrives with almost no overshoot.
    """

    def __init__(self, env: SwapCubes, max_steps: int):
        self.env = env
        self.robot = env.robots[0]
        self.arm = self.robot.arms[0]
        self.controller = self.robot.part_controllers[self.arm]
        out_max = np.asarray(self.controller.output_max, dtype=float)
        self.pos_scale, self.ori_scale = out_max[:3], out_max[3:6]
        self.gripper_dof = self.robot.gripper[self.arm].dof
        self.site = self.robot.eef_site_id[self.arm]
        self.site_name = env.sim.model.site_id2name(self.site)
        self.max_steps = max_steps
        self.steps = 0
        self.grip = -1.0  # open; robosuite grippers take -1 open / +1 close
        self.hz = float(env.control_freq)
        self.sp_pos, self.sp_rot = self.eef_pos, self.eef_rot

    # --- state

    @property
    def eef_pos(self) -> np.ndarray:
        return np.array(self.env.sim.data.site_xpos[self.site])

    @property
    def eef_rot(self) -> np.ndarray:
        return np.array(self.env.sim.data.site_xmat[self.site]).reshape(3, 3)

    def eef_speed(self) -> float:
        return float(np.linalg.norm(self.env.sim.data.get_site_xvelp(self.site_name)))

    def gripper_speed(self) -> float:
        idx = self.robot._ref_gripper_joint_vel_indexes[self.arm]
        return float(np.max(np.abs(self.env.sim.data.qvel[idx]))) if len(idx) else 0.0

    # --- stepping

    def step(self) -> None:
        """One control step towards the current setpoint (delta action in the controller's base frame)."""
        if self.steps >= self.max_steps:
            raise Abort(BUDGET)
        pos_err = self.sp_pos - self.eef_pos
        rot_err = Rotation.from_matrix(self.sp_rot @ self.eef_rot.T).as_rotvec()
        # OSC's "base" input_ref_frame is the arm's mount (`origin_ori`), not the robot base: on Baxter each arm's
        # mount is turned 45 degrees about z (docs/arm.md, "Baxter").
        base_rot = np.asarray(self.controller.origin_ori, dtype=float)
        dpos = np.clip(base_rot.T @ pos_err / self.pos_scale, -1.0, 1.0)
        drot = np.clip(base_rot.T @ rot_err / self.ori_scale, -1.0, 1.0)
        action = self.robot.create_action_vector(
            {self.arm: np.concatenate([dpos, drot]), f"{self.arm}_gripper": np.full(self.gripper_dof, self.grip)}
        )
        try:
            self.env.step(action)
        except ValueError as exc:  # robosuite refuses to step a finished episode (horizon with ignore_done=False)
            raise Abort(EPISODE_DONE) from exc
        self.steps += 1
        reason = check_health(self.env)
        if reason is not None:
            raise Abort(reason)

    def _slide_setpoint(self, target: np.ndarray, rot_target: np.ndarray, speed: float) -> bool:
        """Advance the setpoint towards the waypoint by one step's worth; True once it is there."""
        d = target - self.sp_pos
        n = float(np.linalg.norm(d))
        step = speed / self.hz
        self.sp_pos = target.copy() if n <= step else self.sp_pos + d / n * step
        r = Rotation.from_matrix(rot_target @ self.sp_rot.T).as_rotvec()
        a, astep = float(np.linalg.norm(r)), TURN_SPEED / self.hz
        self.sp_rot = rot_target.copy() if a <= astep else Rotation.from_rotvec(r / a * astep).as_matrix() @ self.sp_rot
        return n <= step and a <= astep

    def move(
        self,
        target: np.ndarray,
        rot_target: np.ndarray,
        *,
        tol: str = "precise",
        name: str = "",
        speed: float | None = None,
    ) -> None:
        """Bring the end effector to ``target`` (world) with orientation ``rot_target``; abort if it can't.

        ``tol`` picks the tolerance (`TOLERANCES`): "precise" for grasp and release poses (tight, and the arm
        must have slowed down), "approach" for the point above them, "transit" for pass-through points. A
        waypoint is abandoned (`UNREACHED`) when its phase budget runs out, or early when the arm is still far
        off (> `STALL_MIN_ERR`) and has made no progress, in position or orientation, for `STALL_S` (out of
        reach, blocked, at a joint limit). Near the target there is no early exit: the Panda's last
        millimetres can take a second or two as its null-space posture drifts.
        """
        target = np.asarray(target, dtype=float)
        pos_tol, ori_tol, settle = TOLERANCES[tol]
        speed = TRANSIT_SPEED if speed is None else speed
        stall_steps = max(5, int(STALL_S * self.hz))
        best, since_best = np.inf, 0
        for _ in range(int(PHASE_BUDGET_S * self.hz)):
            arrived = self._slide_setpoint(target, rot_target, speed)
            dist = float(np.linalg.norm(target - self.eef_pos))
            angle = float(np.linalg.norm(Rotation.from_matrix(rot_target @ self.eef_rot.T).as_rotvec()))
            if arrived and dist < pos_tol and angle < ori_tol and (not settle or self.eef_speed() < SETTLE_VEL):
                return
            progress = dist + ORI_WEIGHT * angle
            if progress < best - 1e-3:
                best, since_best = progress, 0
            elif dist > STALL_MIN_ERR or angle > STALL_MIN_ANGLE:
                since_best += 1
                if since_best > stall_steps:
                    raise Abort(f"{UNREACHED}:{name} ({dist:.3f} m, {np.degrees(angle):.0f} deg short)")
            self.step()
        dist = float(np.linalg.norm(target - self.eef_pos))
        raise Abort(f"{UNREACHED}:{name} (phase budget, {dist:.3f} m short)")

    def actuate(self, grip: float, max_s: float = 1.0) -> None:
        """Open (-1) or close (+1) the gripper at the setpoint, until the fingers stop (at least 0.35 s)."""
        self.grip = grip
        min_steps = max(3, int(0.35 * self.hz))
        for i in range(max(min_steps, int(max_s * self.hz))):
            self.step()
            if i >= min_steps and self.gripper_speed() < 0.01:
                return

    def wait_for_rest(self, labels, max_s: float = 1.5) -> None:
        """Hold the setpoint until the given cubes stop moving (or ``max_s`` passes)."""
        for _ in range(int(max_s * self.hz)):
            poses = [self.env.cube_pose(c) for c in labels]
            if all(np.linalg.norm(p.lin_vel) < 0.01 and np.linalg.norm(p.ang_vel) < 0.1 for p in poses):
                return
            self.step()


def _top_down(rot_now: np.ndarray) -> np.ndarray:
    """The rotation nearest to ``rot_now`` whose approach (z) axis points straight down.

    robosuite's default robot poses already hold the gripper roughly top-down; this removes the small tilt so
    that yaw is the only free angle.
    """
    z_now = rot_now[:, 2]
    down = np.array([0.0, 0.0, -1.0])
    axis = np.cross(z_now, down)
    s, c = np.linalg.norm(axis), float(np.dot(z_now, down))
    if s < 1e-9:
        return rot_now if c > 0 else Rotation.from_rotvec([np.pi, 0, 0]).as_matrix() @ rot_now
    correction = Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()
    return correction @ rot_now


def _yawed(rot: np.ndarray, dyaw: float) -> np.ndarray:
    return Rotation.from_rotvec([0.0, 0.0, dyaw]).as_matrix() @ rot


def _wrap_pi(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def closing_axis_local(env: SwapCubes, drv: Driver) -> np.ndarray:
    """The direction the fingers close along, in the end-effector site's frame (right pad to left pad).

    Read from the pad geoms rather than assumed, because it differs between grippers (the Panda's closes
    along the site's x axis, for example).
    """
    gripper = drv.robot.gripper[drv.arm]
    left = np.array(env.sim.data.get_geom_xpos(gripper.important_geoms["left_fingerpad"][0]))
    right = np.array(env.sim.data.get_geom_xpos(gripper.important_geoms["right_fingerpad"][0]))
    d = drv.eef_rot.T @ (left - right)
    d[2] = 0.0  # the site's z is the approach axis; only the in-plane part matters
    return d / max(np.linalg.norm(d), 1e-9)


def heading(rot: np.ndarray, axis_local: np.ndarray) -> float:
    v = rot @ axis_local
    return float(np.arctan2(v[1], v[0]))


def grip_orientation(
    env: SwapCubes, drv: Driver, face_yaw: float, cube_xy: np.ndarray, other_xy: np.ndarray | None
) -> np.ndarray:
    """Top-down orientation whose fingers close on a pair of faces of a cube with faces at ``face_yaw`` (mod 90).

    Of the four face headings, those within 90 degrees of the reset pose's closing heading are kept (so the
    wrist does not wind up over an episode; the arm's other joints can still wind it, and a turn that would
    bring the last joint near its stop is flipped half a turn, `WRIST_LIMIT_MARGIN`). When the other cube is
    near (any 8-neighbour, up to ~2 cells), the fingers close across the direction to it: the open Panda
    fingers reach ~7 cm along the closing axis but only ~1.1 cm across it, so this is what lets cells be just
    1 cm wider than a cube. Otherwise the smallest rotation from the reset pose wins.
    """
    axis = closing_axis_local(env, drv)
    home = env.home_eef_rot if env.home_eef_rot is not None else drv.eef_rot
    home_heading = heading(home, axis)
    candidates = [face_yaw + k * np.pi / 2 for k in range(4)]
    candidates = [h for h in candidates if abs(_wrap_pi(h - home_heading)) <= np.pi / 2 + 1e-6]
    avoid = None
    if other_xy is not None:
        d = np.asarray(other_xy[:2]) - np.asarray(cube_xy[:2])
        if np.linalg.norm(d) < 1.5 * env.cell_size * np.sqrt(2):
            avoid = np.arctan2(d[1], d[0])

    def score(h: float) -> tuple[float, float]:
        crossing = abs(np.cos(h - avoid)) if avoid is not None else 0.0
        return round(crossing, 3), abs(_wrap_pi(h - home_heading))

    best = min(candidates, key=score)
    rot = _top_down(drv.eef_rot)
    turn = _wrap_pi(best - heading(rot, axis))
    margin = wrist_margin_after(env, drv, turn)
    if margin < WRIST_LIMIT_MARGIN:
        # Two fingers grip the same pair of faces half a turn round, and that turn may keep the wrist off its
        # stop: the arm's other joints wind the wrist up over an episode (Baxter's, docs/arm.md). A flipped turn
        # near half a turn relies on the setpoint sliding the intended way round (the shorter way, with the
        # tilt `_top_down` removes); keeping such flips out made two of Baxter's 50 episodes fail (docs/arm.md).
        flipped = _wrap_pi(turn + np.pi)
        if wrist_margin_after(env, drv, flipped) > margin:
            turn = flipped
    return _yawed(rot, turn)


def wrist_margin_after(env: SwapCubes, drv: Driver, turn: float) -> float:
    """How far (rad) the arm's last joint would stay from its nearer limit after turning the gripper by ``turn``
    about world z (inf for an unlimited joint).

    A prediction: with the gripper pointing down the last joint's axis is vertical, so it takes the whole turn;
    OSC shares some of it out among the other joints.
    """
    model, data = env.sim.model, env.sim.data
    joint = drv.controller.joint_index[-1]
    if not model.jnt_limited[joint]:
        return float("inf")
    lo, hi = model.jnt_range[joint]
    q = data.qpos[model.jnt_qposadr[joint]] + turn * float(data.xaxis[joint][2])
    return float(min(q - lo, hi - q))
