"""`SwapCubes`: the cubes task as a robosuite (1.5) manipulation environment.

The task's cubes (`TaskSpec`; the swap's two: A red, B green; a permute task's up to six, A to F, each its own
colour) rest on cells of a ``grid_size`` x ``grid_size`` grid on the table: cell ``(x, y)`` has its centre at
``grid_origin + (x, y) * cell_size`` in world xy. The TEMP cells are the parking spots. The class follows
robosuite's own ``Lift``/``Stack`` envs; defining it registers ``"SwapCubes"`` with ``robosuite.make`` (robosuite's
``EnvMeta`` registers every ``MujocoEnv`` subclass). Why the default geometry (cell size, cube size, reach):
docs/arm.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.objects import BoxObject
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.mjcf_utils import new_geom
from robosuite.utils.observables import Observable, sensor
from robosuite.utils.transform_utils import convert_quat, quat2mat
from scipy.spatial.transform import Rotation

from src.envs.base import EnvConfigError
from src.task.spec import TaskSpec, as_spec
from src.task.world import Cell, WorldState, sample_initial_state

# Defaults, measured for the Panda (docs/arm.md).
DEFAULT_GRID_SIZE = 10
DEFAULT_CELL_SIZE = 0.04
DEFAULT_CUBE_HALF_SIZE = 0.015
# Where the default grid's centre lies from the robot base, per robot model (others: Panda's): ahead (world x)
# and to the side (world y, from the table's centre line), chosen with `python -m bench.reach` (docs/arm.md).
# Baxter works with its right arm, mounted 0.22 m to the base's right (its shoulder joint 0.26 m): its grid lies
# beyond that shoulder.
GRID_CENTRE_FROM_BASE = {"Panda": (0.47, 0.0), "UR5e": (0.56, 0.0), "Kinova3": (0.40, 0.0), "Baxter": (0.55, -0.35)}
# Table (x depth, y width, thickness) per robot model (others: robosuite's 0.8 m square): Baxter's grid, off to
# its right, needs a 1.2 m wide table.
TABLE_SIZE = {"Baxter": (0.8, 1.2, 0.05)}
DEFAULT_TABLE_SIZE = (0.8, 0.8, 0.05)

# Horizontal distance (m) from the robot base within which top-down picks at table height succeeded in our
# reach sweeps (grasp-site 1.5 cm above the table, approached from 10 cm); a grid with any cell outside this
# annulus is rejected at construction. Robots not listed get the Panda's numbers. For Kinova3 and Baxter the
# range is only that of the probed grid (its nearest edge to its farthest corner), not a measured annulus; for
# Baxter it is measured from the torso, so it cannot tell the right arm's side from the left's.
REACH = {
    "Panda": (0.25, 0.72),
    "UR5e": (0.33, 0.85),
    "Kinova3": (0.22, 0.62),
    "Baxter": (0.40, 0.91),
}
# The gripper each robot swaps with under env.gripper=default: UR5e's Robotiq85 does not close in robosuite 1.5,
# and Kinova3's three-finger hand did not hold a 3 cm cube (docs/arm.md).
GRIPPER_FOR = {"UR5e": "PandaGripper", "Kinova3": "PandaGripper"}
# Collision geoms switched off per robot model: robosuite's Sawyer has its first link touching the arm's base at
# the reset pose, and Baxter's right elbow meets the torso's collision mesh over most of the grid; the friction of
# either contact holds the shoulder still, so the arm stalls short of the cube (docs/arm.md, "Other robots").
SELF_CONTACT_OFF = {"Sawyer": ("robot0_link0_collision",), "Baxter": ("robot0_base_link_col",)}
# Joint dry friction (MuJoCo frictionloss, N m) per robot model, replacing the model's. robosuite's Baxter has the
# Panda's 0.1 N m on joints with 1/100 of its armature, so the force OSC applies per millimetre of error is below
# that friction and the gripper stops 4-9 mm short of a grasp pose; at 0.02 it arrives (docs/arm.md, "Baxter").
JOINT_FRICTIONLOSS = {"Baxter": 0.02}

# The drawn board (visual only): cell shades, key-cell markers (A's start red, B's start green, TEMP blue; faint,
# so that the camera observer's colour detector tells them from the cubes: docs/perception.md), and
# the camera that frames the board and the gripper for videos.
BOARD_LIGHT, BOARD_DARK = [0.93, 0.91, 0.86, 1.0], [0.55, 0.52, 0.48, 1.0]
MARKERS = {
    "marker_a0": [0.95, 0.25, 0.25, 0.3],
    "marker_b0": [0.25, 0.85, 0.3, 0.3],
    "marker_temp": [0.25, 0.45, 0.95, 0.3],
}
BOARD_CAMERA = "boardview"
# The cubes' labels and colours, in cube order: plain saturated hues far enough apart on the hue circle for the
# colour detector (src/envs/arm/perception.py, HSV_BANDS). The swap uses A and B.
CUBE_LABELS = ("A", "B", "C", "D", "E", "F")
CUBE_RGBA = {
    "A": [0.85, 0.08, 0.08, 1.0],  # red
    "B": [0.08, 0.65, 0.15, 1.0],  # green
    "C": [0.10, 0.25, 0.90, 1.0],  # blue
    "D": [0.85, 0.75, 0.05, 1.0],  # yellow
    "E": [0.75, 0.10, 0.75, 1.0],  # magenta
    "F": [0.05, 0.70, 0.75, 1.0],  # cyan
}
# A permute task's markers (faint, as the swap's): each start cell in the colour of the cube that starts there mixed
# halfway to white, and the TEMP cells light grey (blue is cube C's colour there). Unmixed, the yellow and magenta
# markers (and under some lights the red one) rendered as saturated as a pale cube (up to 183 where the colour
# detector's floors are 130-160) and passed for a second cube; mixed 0.4 to white they stayed under 105 under the
# randomiser.
MARKER_WHITE_MIX = 0.5
TEMP_MARKER_RGBA = [0.8, 0.8, 0.8, 0.3]
# The board's fiducials (visual only): four ArUco markers of OpenCV's 4x4 dictionary (ids 0-3) printed beside the
# board as a real table could carry them, each 6 x 6 modules of 7 mm (4.2 cm, with a white margin of one module).
# Placed where the perception camera sees them whole with the arm retracted: two beside the board's far half, two
# beyond its near edge (`SwapCubes.fiducial_corners`).
FIDUCIAL_DICTIONARY = "DICT_4X4_50"
FIDUCIALS = (0, 1, 2, 3)
FIDUCIAL_MODULE = 0.007  # m
# The fixed camera the camera observer reads the board through (src/envs/arm/perception.py): steep, from beyond
# the board's far side, so the arm (reaching in from the near side) hides as little of it as it can.
PERCEPTION_CAMERA = "perceptionview"
PERCEPTION_EYE = (0.30, 0.0, 0.75)  # m from the board's centre
PERCEPTION_FOVY = 40.0  # degrees

# Tolerances used by `_check_success` and the observation encoder.
REST_LIN_VEL = 0.02  # m/s: below this a cube counts as at rest
REST_ANG_VEL = 0.2  # rad/s
TILT_TOL_DEG = 15.0  # a cube is flat on a face when some body axis is within this of vertical
ON_TABLE_TOL = 0.01  # m: |cube z - (table top + half size)| below this counts as resting on the table


@dataclass(frozen=True)
class CubePose:
    """World pose and motion of one cube, read from the simulator."""

    pos: np.ndarray  # (3,) world position of the body
    quat: np.ndarray  # (4,) xyzw, robosuite's convention
    lin_vel: np.ndarray  # (3,) world frame
    ang_vel: np.ndarray  # (3,)


def tilt_deg(quat_xyzw: np.ndarray) -> float:
    """Angle (degrees) between world up and the cube's body axis nearest to it.

    A cube is symmetric, so "upright" is any face down: this is 0 for a cube lying flat on any face and 45-55
    for one balanced on an edge or corner. Its z axis alone is the rest of the quaternion check.
    """
    rot = quat2mat(np.asarray(quat_xyzw, dtype=float))
    # Row 2 of R holds the world-z component of each body axis.
    cos_best = float(np.max(np.abs(rot[2, :])))
    return float(np.degrees(np.arccos(np.clip(cos_best, -1.0, 1.0))))


def yaw_of(quat_xyzw: np.ndarray) -> float:
    """Yaw (rad) of a flat-lying cube about world z, modulo its 90 degree symmetry, in (-pi/4, pi/4]."""
    rot = quat2mat(np.asarray(quat_xyzw, dtype=float))
    # Take the body axis lying most horizontally along world x-y and read its heading.
    horizontal = [rot[:, i] for i in range(3) if abs(rot[2, i]) < 0.7]
    axis = horizontal[0] if horizontal else rot[:, 0]
    yaw = float(np.arctan2(axis[1], axis[0]))
    return wrap_quarter_turn(yaw)


def wrap_quarter_turn(angle: float) -> float:
    """Wrap an angle to (-pi/4, pi/4], the range that matters for a shape with 90 degree symmetry."""
    return float(-((-angle + np.pi / 4) % (np.pi / 2) - np.pi / 4))


def _look_at_quat(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """MuJoCo camera orientation (w, x, y, z) at ``eye`` looking at ``target``, world z up (cameras look along -z)."""
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    x, y, z, w = Rotation.from_matrix(np.stack([right, up, -forward], axis=1)).as_quat()
    return np.array([w, x, y, z])


class SwapCubes(ManipulationEnv):
    """Swap two cubes on a table grid with a single arm.

    Args (beyond robosuite's usual ``Lift`` args, which keep their meaning):
        grid_size: cells per side, as in `src.task.world`.
        cell_size: metres between neighbouring cell centres.
        grid_origin: world ``(x, y)`` of cell ``(0, 0)``'s centre; ``None`` centres the grid
            `GRID_CENTRE_FROM_BASE` from the robot base.
        table_full_size: the table's (x, y, thickness); ``None`` takes `TABLE_SIZE` for the robot model
            (robosuite's 0.8 m square for most).
        cube_half_size: half the cube's edge (m).
        success_tol: how far (m, in xy) a cube may rest from the other's start-cell centre and still count as
            swapped; defaults to 0.4 * ``cell_size``.
        seed: seeds both robosuite's ``rng`` (robot initialisation noise) and a separate generator for the cells,
            so the n-th `reset` lays out ``sample_initial_state(task, grid_size, np.random.default_rng(seed))``'s
            n-th draw whatever else consumes ``self.rng``.
        task: the `TaskSpec` (or its settings; None: the swap) whose cubes the scene holds; one cube count.
        fiducials: draw the board's four ArUco markers beside it (`FIDUCIALS`), from which the camera observer
            fits the camera's pose in every frame (``env.perception.board=markers``).
        distractors: how many cube-sized boxes in the cubes' colours stand on the table off the board (visual
            only), put in view by `place_distractors` (``env.perception.distractors``).

    Differences from robosuite's defaults, and why: ``use_camera_obs`` and ``has_offscreen_renderer`` default to
    False (the planner reads a symbolic observation); ``hard_reset`` defaults to False (the model never
    changes between episodes, and re-compiling the MJCF costs ~0.3 s per reset); ``ignore_done`` defaults to
    True because the motion primitives carry their own step budgets.

    Raises:
        EnvConfigError: when a cell of the grid lies off the table or outside the robot's reach (`REACH`).
    """

    def __init__(
        self,
        robots,
        env_configuration="default",
        controller_configs=None,
        gripper_types="default",
        base_types="default",
        initialization_noise="default",
        table_full_size=None,  # None: `TABLE_SIZE` for the robot model
        table_friction=(1.0, 5e-3, 1e-4),
        grid_size: int = DEFAULT_GRID_SIZE,
        cell_size: float = DEFAULT_CELL_SIZE,
        grid_origin=None,
        cube_half_size: float = DEFAULT_CUBE_HALF_SIZE,
        success_tol: float | None = None,
        use_camera_obs=False,
        use_object_obs=True,
        reward_scale=1.0,
        reward_shaping=False,
        has_renderer=False,
        has_offscreen_renderer=False,
        render_camera="frontview",
        render_collision_mesh=False,
        render_visual_mesh=True,
        render_gpu_device_id=-1,
        control_freq=20,
        lite_physics=True,
        horizon=1000,
        ignore_done=True,
        hard_reset=False,
        camera_names="agentview",
        camera_heights=256,
        camera_widths=256,
        camera_depths=False,
        camera_segmentations=None,
        renderer="mjviewer",
        renderer_config=None,
        seed=None,
        task=None,
        fiducials: bool = False,
        distractors: int = 0,
    ):
        self.task: TaskSpec = as_spec(task)
        self.fiducials = bool(fiducials)
        if isinstance(distractors, bool) or not isinstance(distractors, int) or not 0 <= distractors <= 12:
            raise EnvConfigError(f"env.perception.distractors={distractors!r} is not allowed; give 0 to 12 boxes")
        self.distractors = distractors
        if len(self.task.n_cubes) > 1:
            raise EnvConfigError(
                f"task.n_cubes={list(self.task.n_cubes)} is not allowed on the arm: its scene holds one cube count; "
                "give one number"
            )
        self.cube_labels = CUBE_LABELS[: self.task.n_max]
        if grid_size < 2:
            raise EnvConfigError(f"grid_size must be >= 2 to hold A, B and TEMP on distinct cells, got {grid_size}")
        if cell_size <= 2 * cube_half_size:
            raise EnvConfigError(
                f"env.cell_size={cell_size} must exceed the cube's edge {2 * cube_half_size}, or cubes on "
                "neighbouring cells overlap"
            )
        self._table_size_arg = None if table_full_size is None else tuple(table_full_size)
        # Resolved per robot model in `_load_model` (`TABLE_SIZE`) when not given.
        self.table_full_size = self._table_size_arg or DEFAULT_TABLE_SIZE
        self.table_friction = table_friction
        self.table_offset = np.array((0, 0, 0.8))
        self.grid_size = int(grid_size)
        self.cell_size = float(cell_size)
        self.cube_half_size = float(cube_half_size)
        self.success_tol = 0.4 * self.cell_size if success_tol is None else float(success_tol)
        self._grid_origin_arg = None if grid_origin is None else np.asarray(grid_origin, dtype=float)[:2]
        self.grid_origin = self._grid_origin_arg  # resolved once the robot base is known (`_load_model`)

        self.reward_scale = reward_scale
        self.reward_shaping = reward_shaping
        self.use_object_obs = use_object_obs

        self._cell_seed = seed
        self._cell_rng = np.random.default_rng(seed)
        self._requested_state: WorldState | None = None
        self.world_state: WorldState | None = None
        self.home_eef_rot: np.ndarray | None = None

        super().__init__(
            robots=robots,
            env_configuration=env_configuration,
            controller_configs=controller_configs,
            base_types=base_types,
            gripper_types=gripper_types,
            initialization_noise=initialization_noise,
            use_camera_obs=use_camera_obs,
            has_renderer=has_renderer,
            has_offscreen_renderer=has_offscreen_renderer,
            render_camera=render_camera,
            render_collision_mesh=render_collision_mesh,
            render_visual_mesh=render_visual_mesh,
            render_gpu_device_id=render_gpu_device_id,
            control_freq=control_freq,
            lite_physics=lite_physics,
            horizon=horizon,
            ignore_done=ignore_done,
            hard_reset=hard_reset,
            camera_names=camera_names,
            camera_heights=camera_heights,
            camera_widths=camera_widths,
            camera_depths=camera_depths,
            camera_segmentations=camera_segmentations,
            renderer=renderer,
            renderer_config=renderer_config,
            seed=seed,
        )
        # Construction ran `_reset_internal` once and drew a layout; restart the cell generator so the first
        # user-visible `reset()` is draw number one (see the class docstring).
        self._cell_rng = np.random.default_rng(seed)
        try:
            self._validate_grid()
        except EnvConfigError:
            self.close()
            raise

    # ------------------------------------------------------------------ grid geometry

    @property
    def table_top_z(self) -> float:
        return float(self.table_offset[2])

    def cell_to_world(self, cell: Cell) -> np.ndarray:
        """World position (3,) of a cube resting at the centre of ``cell`` (z is the cube's centre)."""
        x, y = cell
        xy = self.grid_origin + self.cell_size * np.array([x, y], dtype=float)
        return np.array([xy[0], xy[1], self.table_top_z + self.cube_half_size])

    @property
    def board_centre(self) -> np.ndarray:
        """World (x, y) of the board's centre."""
        return 0.5 * (self.cell_to_world((0, 0))[:2] + self.cell_to_world((self.grid_size - 1,) * 2)[:2])

    def world_to_cell(self, xy) -> Cell | None:
        """The cell whose centre is nearest to world ``xy`` (the first two entries are used); None off the grid."""
        rel = (np.asarray(xy, dtype=float)[:2] - self.grid_origin) / self.cell_size
        if not np.all(np.isfinite(rel)):
            return None
        ix, iy = (int(v) for v in np.rint(rel))
        if 0 <= ix < self.grid_size and 0 <= iy < self.grid_size:
            return ix, iy
        return None

    def corner_cells(self) -> list[Cell]:
        g = self.grid_size - 1
        return [(0, 0), (g, 0), (0, g), (g, g)]

    def _validate_grid(self) -> None:
        """Reject a grid with a cell off the table or outside the robot's top-down reach annulus (`REACH`)."""
        half_x, half_y = self.table_full_size[0] / 2, self.table_full_size[1] / 2
        margin = self.cube_half_size + 0.01
        robot = self.robots[0]
        name = type(robot.robot_model).__name__
        base_xy = np.asarray(robot.base_pos, dtype=float)[:2]
        r_min, r_max = REACH.get(name, REACH["Panda"])
        fix = f"adjust env.cell_size={self.cell_size} or env.grid_origin={tuple(np.round(self.grid_origin, 4))}"
        for cell in self.corner_cells():
            p = self.cell_to_world(cell)
            dx, dy = p[0] - self.table_offset[0], p[1] - self.table_offset[1]
            if abs(dx) > half_x - margin or abs(dy) > half_y - margin:
                raise EnvConfigError(
                    f"grid corner {cell} at world xy ({p[0]:.3f}, {p[1]:.3f}) is off the table "
                    f"(table half sizes {half_x:.3f} x {half_y:.3f}); {fix}"
                )
            far = float(np.linalg.norm(p[:2] - base_xy))
            if far > r_max:
                raise EnvConfigError(
                    f"grid corner {cell} at world xy ({p[0]:.3f}, {p[1]:.3f}) is {far:.3f} m from the {name} base, "
                    f"beyond its top-down reach of {r_max} m; {fix}"
                )
        # The grid point nearest the base may be an edge's midpoint, not a corner: clamp the base into the
        # rectangle spanned by the cell centres.
        lo, hi = self.cell_to_world((0, 0))[:2], self.cell_to_world((self.grid_size - 1,) * 2)[:2]
        near = float(np.linalg.norm(np.clip(base_xy, lo, hi) - base_xy))
        if near < r_min:
            raise EnvConfigError(
                f"part of the grid is {near:.3f} m from the {name} base, closer than its top-down reach allows "
                f"({r_min} m: the elbow folds to its limit); {fix}"
            )

    # ------------------------------------------------------------------ robosuite hooks

    def reward(self, action=None):
        """Sparse: ``reward_scale`` once every cube is on its goal (`_check_success`), else 0.

        With ``reward_shaping``, an unfinished task earns ``0.9 * reward_scale`` times the mean over the cubes
        of ``1 - tanh(10 d)``, d the xy distance (m) to the cube's goal cell, so only a finished task earns the
        full reward.
        """
        if self._check_success():
            reward = 1.0
        elif self.reward_shaping and self.world_state is not None:
            near = [
                1 - np.tanh(10 * np.linalg.norm(self.cube_pose(i).pos[:2] - self.cell_to_world(goal)[:2]))
                for i, goal in enumerate(self.world_state.goals)
            ]
            reward = float(np.mean(near)) * 0.9
        else:
            reward = 0.0
        if self.reward_scale is not None:
            reward *= self.reward_scale
        return reward

    def _load_model(self):
        """Table arena, the robot at the table's edge, and the task's cubes (placed later by `_reset_internal`)."""
        super()._load_model()

        robot_model = self.robots[0].robot_model
        model_name = type(robot_model).__name__
        if self._table_size_arg is None:
            self.table_full_size = TABLE_SIZE.get(model_name, DEFAULT_TABLE_SIZE)
        xpos = robot_model.base_xpos_offset["table"](self.table_full_size[0])
        robot_model.set_base_xpos(xpos)
        off = SELF_CONTACT_OFF.get(model_name, ())
        for geom in robot_model.worldbody.iter("geom"):
            if geom.get("name") in off:
                geom.set("contype", "0")
                geom.set("conaffinity", "0")
        if model_name in JOINT_FRICTIONLOSS:  # every joint of the model: both of Baxter's arms
            robot_model.set_joint_attribute("frictionloss", np.full(robot_model.dof, JOINT_FRICTIONLOSS[model_name]))
        if self._grid_origin_arg is None:
            # Centre the grid in front of the base; xpos is relative to the world origin (arena origin is 0).
            ahead, side = GRID_CENTRE_FROM_BASE.get(model_name, GRID_CENTRE_FROM_BASE["Panda"])
            centre = np.array([xpos[0] + ahead, self.table_offset[1] + side])
            self.grid_origin = centre - self.cell_size * (self.grid_size - 1) / 2
        else:
            self.grid_origin = self._grid_origin_arg

        mujoco_arena = TableArena(
            table_full_size=self.table_full_size,
            table_friction=self.table_friction,
            table_offset=self.table_offset,
        )
        mujoco_arena.set_origin([0, 0, 0])
        self._draw_board(mujoco_arena)

        # Plain saturated colours, not robosuite's wood textures (whose green is half as saturated as the faint
        # markers): what the camera observer's colour detector separates from the board (docs/perception.md).
        h = [self.cube_half_size] * 3
        self.cube_objects = [
            BoxObject(name=f"cube{label}", size_min=h, size_max=h, rgba=CUBE_RGBA[label]) for label in self.cube_labels
        ]

        self.model = ManipulationTask(
            mujoco_arena=mujoco_arena,
            mujoco_robots=[robot.robot_model for robot in self.robots],
            mujoco_objects=list(self.cube_objects),
        )

    @property
    def cube_a(self) -> BoxObject:
        return self.cube_objects[0]

    @property
    def cube_b(self) -> BoxObject:
        return self.cube_objects[1]

    @property
    def markers(self) -> dict[str, list[float]]:
        """The drawn key-cell markers, by geom name: the swap's three (A's start, B's start, TEMP), or a permute
        task's start cells (in the colour of the cube starting there) and TEMP cells."""
        if self.task.is_swap:
            return MARKERS
        starts = {
            f"marker_start{i}": [*(c + MARKER_WHITE_MIX * (1.0 - c) for c in CUBE_RGBA[label][:3]), 0.3]
            for i, label in enumerate(self.cube_labels)
        }
        return {**starts, **{f"marker_temp{j}": TEMP_MARKER_RGBA for j in range(self.task.n_temps)}}

    def _draw_board(self, arena: TableArena) -> None:
        """The 10x10 chessboard on the table, markers for A's start, B's start and TEMP, and a camera that frames
        the board and the gripper. Visual only (contype 0): the physics is that of a bare table."""
        top = self.table_top_z
        half = 0.5 * self.cell_size
        for x in range(self.grid_size):
            for y in range(self.grid_size):
                centre = self.cell_to_world((x, y))
                shade = BOARD_LIGHT if (x + y) % 2 == 0 else BOARD_DARK
                arena.worldbody.append(
                    new_geom(
                        name=f"board_{x}_{y}",
                        type="box",
                        size=[half, half, 0.0003],
                        pos=[centre[0], centre[1], top + 0.0003],
                        rgba=shade,
                        contype=0,
                        conaffinity=0,
                        group=1,
                    )
                )
        for name, rgba in self.markers.items():
            arena.worldbody.append(
                new_geom(
                    name=name,
                    type="box",
                    size=[0.8 * half, 0.8 * half, 0.0004],
                    pos=[0, 0, top + 0.0007],
                    rgba=rgba,
                    contype=0,
                    conaffinity=0,
                    group=1,
                )
            )
        if self.fiducials:
            self._draw_fiducials(arena)
        self._draw_distractors(arena)
        lo, hi = self.cell_to_world((0, 0)), self.cell_to_world((self.grid_size - 1,) * 2)
        centre = 0.5 * (lo + hi)
        # From beyond the board's far side, looking back at it and the arm at ~50 degrees.
        eye = centre + np.array([0.5, 0.0, 0.55])
        arena.set_camera(
            BOARD_CAMERA, eye, _look_at_quat(eye, centre + np.array([-0.08, 0.0, 0.0])), camera_attribs={"fovy": "45"}
        )
        board = np.r_[centre[:2], top]
        eye = board + np.array(PERCEPTION_EYE)
        arena.set_camera(
            PERCEPTION_CAMERA, eye, _look_at_quat(eye, board), camera_attribs={"fovy": str(PERCEPTION_FOVY)}
        )

    def _fiducial_centres(self) -> list[np.ndarray]:
        """World (x, y) of each marker's centre, in `FIDUCIALS` order: beside the board's far half (-x, away from
        the perception camera), then beyond its near edge."""
        half, side = 0.5 * self.cell_size * self.grid_size, 8 * FIDUCIAL_MODULE
        beside, beyond = half + 0.5 * side + 0.005, half + 0.5 * side + 0.002
        offsets = [(-0.55 * half, -beside), (-0.55 * half, beside), (beyond, 0.6 * half), (beyond, -0.6 * half)]
        return [self.board_centre + np.array(o) for o in offsets]

    def _fiducial_image(self, marker: int) -> np.ndarray:
        import cv2

        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, FIDUCIAL_DICTIONARY))
        return cv2.aruco.generateImageMarker(dictionary, marker, 6)  # one pixel per module, 0 black

    def _module_to_world(self, centre: np.ndarray, row: float, col: float) -> np.ndarray:
        # A marker image's rows run along -x, its columns along -y: seen from above it reads as printed, not mirrored.
        return np.array([centre[0] - (row - 2.5) * FIDUCIAL_MODULE, centre[1] - (col - 2.5) * FIDUCIAL_MODULE])

    @property
    def fiducial_corners(self) -> dict[int, np.ndarray]:
        """Each marker's four outer corners in the world, (4, 3), in OpenCV's order (the marker image's top-left,
        top-right, bottom-right, bottom-left), at the height of the printed modules."""
        z = self.table_top_z + 0.0011
        out = {}
        for marker, centre in zip(FIDUCIALS, self._fiducial_centres(), strict=True):
            corners = [(-0.5, -0.5), (-0.5, 5.5), (5.5, 5.5), (5.5, -0.5)]  # (row, col) of top-left, top-right, ...
            out[marker] = np.array([[*self._module_to_world(centre, r, c), z] for r, c in corners])
        return out

    def _draw_fiducials(self, arena: TableArena) -> None:
        top, m = self.table_top_z, FIDUCIAL_MODULE
        for marker, centre in zip(FIDUCIALS, self._fiducial_centres(), strict=True):
            arena.worldbody.append(
                new_geom(name=f"fiducial{marker}", type="box", size=[4 * m, 4 * m, 0.0003],
                         pos=[*centre, top + 0.0003], rgba=[1, 1, 1, 1], contype=0, conaffinity=0, group=1)
            )  # fmt: skip
            image = self._fiducial_image(marker)
            for row, col in zip(*np.nonzero(image == 0), strict=True):
                xy = self._module_to_world(centre, row, col)
                arena.worldbody.append(
                    new_geom(name=f"fiducial{marker}_{row}_{col}", type="box", size=[m / 2, m / 2, 0.0004],
                             pos=[*xy, top + 0.0007], rgba=[0, 0, 0, 1], contype=0, conaffinity=0, group=1)
                )  # fmt: skip

    def _draw_distractors(self, arena: TableArena) -> None:
        h = self.cube_half_size
        for k in range(self.distractors):
            label = CUBE_LABELS[k % len(CUBE_LABELS)]
            arena.worldbody.append(
                new_geom(name=f"distractor{k}", type="box", size=[h, h, h], pos=[0, 0, -1.0],
                         rgba=CUBE_RGBA[label], contype=0, conaffinity=0, group=1)
            )  # fmt: skip

    def place_distractors(self, rng: np.random.Generator) -> None:
        """Stand the distractors on the table where the perception camera sees them: off the board (their centre
        three quarters of a cell beyond its edge or more), beside it or beyond its near edge, clear of the markers and
        of each other, at a random yaw."""
        half, cell = 0.5 * self.cell_size * self.grid_size, self.cell_size
        keep_clear = [*self._fiducial_centres()] if self.fiducials else []
        placed = []
        for k in range(self.distractors):
            for _ in range(1000):
                # In the perception camera's view: a band beside the board and beyond its near edge.
                xy = self.board_centre + rng.uniform(
                    [-half, -half - 1.8 * cell], [half + 1.6 * cell, half + 1.8 * cell]
                )
                rel = np.abs(xy - self.board_centre)
                if rel.max() < half + 0.75 * cell:  # on the board, or touching its edge
                    continue
                if any(np.linalg.norm(xy - c) < 0.05 for c in [*keep_clear, *placed]):
                    continue
                break
            placed.append(xy)
            gid = self.sim.model.geom_name2id(f"distractor{k}")
            self.sim.model.geom_pos[gid] = [*xy, self.table_top_z + self.cube_half_size]
            yaw = rng.uniform(0, np.pi / 2)
            self.sim.model.geom_quat[gid] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
        self.sim.forward()

    def mark_key_cells(self, state: WorldState) -> None:
        """Move the drawn markers of the start cells and the TEMP cells to ``state``'s cells."""
        cells = (state.a0, state.b0, state.temp) if self.task.is_swap else (*state.starts, *state.temps)
        for name, cell in zip(self.markers, cells, strict=True):
            gid = self.sim.model.geom_name2id(name)
            self.sim.model.geom_pos[gid][:2] = self.cell_to_world(cell)[:2]

    def _setup_references(self):
        super()._setup_references()
        self.cube_body_ids = [self.sim.model.body_name2id(obj.root_body) for obj in self.cube_objects]

    def _setup_observables(self):
        """Cube poses and gripper-to-cube vectors, as in ``Stack`` (names: ``cube_a_pos``, ``cube_a_quat``, ...)."""
        observables = super()._setup_observables()
        if not self.use_object_obs:
            return observables
        modality = "object"
        sensors, cubes = [], []
        for i, label in enumerate(self.cube_labels):
            cube = f"cube_{label.lower()}"
            cubes.append(cube)
            sensors += self._cube_sensors(i, cube, modality)
        arm_prefixes = self._get_arm_prefixes(self.robots[0], include_robot_name=False)
        full_prefixes = self._get_arm_prefixes(self.robots[0])
        sensors += [
            self._get_obj_eef_sensor(full_pf, f"{cube}_pos", f"{arm_pf}gripper_to_{cube}", modality)
            for arm_pf, full_pf in zip(arm_prefixes, full_prefixes, strict=True)
            for cube in cubes
        ]
        for s in sensors:
            observables[s.__name__] = Observable(name=s.__name__, sensor=s, sampling_rate=self.control_freq)
        return observables

    def _cube_sensors(self, i: int, cube: str, modality: str) -> list:
        """The position and orientation sensors of cube ``i``, named ``<cube>_pos`` and ``<cube>_quat``."""

        def pos(obs_cache):
            return np.array(self.sim.data.body_xpos[self.cube_body_ids[i]])

        def quat(obs_cache):
            return convert_quat(np.array(self.sim.data.body_xquat[self.cube_body_ids[i]]), to="xyzw")

        pos.__name__, quat.__name__ = f"{cube}_pos", f"{cube}_quat"
        return [sensor(modality=modality)(pos), sensor(modality=modality)(quat)]

    def _reset_internal(self):
        """Reset the robot, draw (or take the requested) cells and put the cubes on them, at rest."""
        super()._reset_internal()
        if self.deterministic_reset:  # restoring from an xml/state: the cube poses come with it
            return
        if self._requested_state is not None:
            state, self._requested_state = self._requested_state, None
        else:
            state = sample_initial_state(self.task, self.grid_size, self._cell_rng)
        self.world_state = state
        self.mark_key_cells(state)
        for obj, cell in zip(self.cube_objects, state.cubes, strict=True):
            self._put_cube(obj, cell)
        # The primitives choose wrist yaws relative to the reset pose, so their turns do not accumulate over an
        # episode towards the wrist's joint limit (`grip_orientation`); forward() makes the site pose reflect
        # the new joint state.
        self.sim.forward()
        arm = self.robots[0].arms[0]
        self.home_eef_rot = np.array(self.sim.data.site_xmat[self.robots[0].eef_site_id[arm]]).reshape(3, 3)

    def reset_to(self, a: Cell, b: Cell, temp: Cell):
        """The swap's `reset_to_state`: A on ``a``, B on ``b``, TEMP on ``temp``."""
        a, b, temp = tuple(a), tuple(b), tuple(temp)
        return self.reset_to_state(WorldState.swap(self.grid_size, a, b, temp, a, b))

    def reset_to_state(self, state: WorldState):
        """Reset with a chosen start (every cube on its start cell) instead of a random draw (tests, replays);
        does not consume the cell rng."""
        cells = [*state.starts, *state.temps]
        if (
            len(set(cells)) != len(cells)
            or state.n != len(self.cube_objects)
            or not all(0 <= c < self.grid_size for cell in cells for c in cell)
        ):
            raise ValueError(
                f"a start must put {len(self.cube_objects)} cubes and the TEMP cells on distinct cells of a "
                f"{self.grid_size}-grid, got {cells}"
            )
        self._requested_state = WorldState(self.grid_size, state.starts, state.starts, state.goals, state.temps)
        return self.reset()

    # ------------------------------------------------------------------ task state

    @property
    def a0(self) -> Cell:
        return self.world_state.a0

    @property
    def b0(self) -> Cell:
        return self.world_state.b0

    @property
    def temp(self) -> Cell:
        return self.world_state.temp

    def cube_index(self, cube) -> int:
        """The index of ``cube``: its label ("A", "b", ...), its index, or its BoxObject."""
        if isinstance(cube, BoxObject):
            return self.cube_objects.index(cube)
        if isinstance(cube, str) and cube.upper() in self.cube_labels:
            return self.cube_labels.index(cube.upper())
        if isinstance(cube, int | np.integer) and 0 <= cube < len(self.cube_objects):
            return int(cube)
        raise ValueError(f"cube must be one of {list(self.cube_labels)}, an index or a BoxObject, got {cube!r}")

    def _robot_root(self) -> int:
        model = self.sim.model
        return model.body_rootid[model.body_name2id(self.robots[0].robot_model.root_body)]

    @property
    def robot_geoms(self) -> np.ndarray:
        """The ids of the robot's geoms (arm, gripper, mount): those of the bodies under its root body."""
        return np.flatnonzero(self.sim.model.body_rootid[self.sim.model.geom_bodyid] == self._robot_root())

    @property
    def robot_sites(self) -> np.ndarray:
        """The ids of the robot's sites (the gripper's drawn grip site among them), as `robot_geoms`."""
        return np.flatnonzero(self.sim.model.body_rootid[self.sim.model.site_bodyid] == self._robot_root())

    def cube_object(self, cube) -> BoxObject:
        """The BoxObject for ``cube``: its label (any case), its index (`src.task.world.CUBE_A`, ...) or the object."""
        return self.cube_objects[self.cube_index(cube)]

    def cube_pose(self, cube) -> CubePose:
        i = self.cube_index(cube)
        obj, body = self.cube_objects[i], self.cube_body_ids[i]
        qvel = np.array(self.sim.data.get_joint_qvel(obj.joints[0]))
        return CubePose(
            pos=np.array(self.sim.data.body_xpos[body]),
            quat=convert_quat(np.array(self.sim.data.body_xquat[body]), to="xyzw"),
            lin_vel=qvel[:3],
            ang_vel=qvel[3:],
        )

    def is_grasping(self, cube) -> bool:
        """robosuite's grasp check: both finger pads touch the cube."""
        return bool(self._check_grasp(gripper=self.robots[0].gripper, object_geoms=self.cube_object(cube)))

    def cube_resting(self, cube) -> bool:
        """At rest, flat on a face, on the table top and not held."""
        p = self.cube_pose(cube)
        return bool(
            np.linalg.norm(p.lin_vel) < REST_LIN_VEL
            and np.linalg.norm(p.ang_vel) < REST_ANG_VEL
            and tilt_deg(p.quat) < TILT_TOL_DEG
            and abs(p.pos[2] - (self.table_top_z + self.cube_half_size)) < ON_TABLE_TOL
            and not self.is_grasping(cube)
        )

    def is_solved(self) -> bool:
        """Every cube rests within ``success_tol`` (xy) of its goal cell (the swap: the other's start cell)."""
        return self._check_success()

    def move_cube(self, cube, cell: Cell, offset=(0.0, 0.0), yaw_deg: float = 0.0) -> None:
        """Put a resting cube on ``cell`` at rest, as a person would (a disturbance); the arm is not stepped.
        ``offset`` (m, x and y from the cell's centre) and ``yaw_deg`` place it as a placed cube may come to rest."""
        self.move_cubes({cube: (cell, offset, yaw_deg)})

    def move_cubes(self, placements: dict) -> None:
        """`move_cube` for several cubes at once, ``{cube: (cell, offset, yaw_deg)}``: all are put down before the
        one forward, so that no cube is computed inside another's old place, where MuJoCo's box-box collision can
        abort the process (docs/perception.md)."""
        for cube, (cell, offset, yaw_deg) in placements.items():
            self._put_cube(self.cube_object(cube), cell, offset, yaw_deg)
        self.sim.forward()

    def _put_cube(self, obj: BoxObject, cell: Cell, offset=(0.0, 0.0), yaw_deg: float = 0.0) -> None:
        """On the cell's centre (square to it by default), at rest, a hair above the table so the first contact
        is gentle."""
        pos = self.cell_to_world(cell)
        pos[:2] += np.asarray(offset, dtype=float)
        pos[2] += 0.001
        half = np.radians(yaw_deg) / 2
        quat = [np.cos(half), 0.0, 0.0, np.sin(half)]  # wxyz, about z
        self.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([pos, quat]))
        self.sim.data.set_joint_qvel(obj.joints[0], np.zeros(6))

    def _check_success(self):
        """robosuite's success hook: see `is_solved`."""
        if self.world_state is None:
            return False
        for cube, goal in enumerate(self.world_state.goals):
            if not self.cube_resting(cube):
                return False
            if np.linalg.norm(self.cube_pose(cube).pos[:2] - self.cell_to_world(goal)[:2]) > self.success_tol:
                return False
        return True

    def visualize(self, vis_settings):
        super().visualize(vis_settings=vis_settings)
        if vis_settings["grippers"]:
            self._visualize_gripper_to_target(gripper=self.robots[0].gripper, target=self.cube_a)


__all__ = ["SwapCubes", "EnvConfigError", "CubePose", "tilt_deg", "yaw_of", "wrap_quarter_turn", "REACH"]
