"""What the arm's planner sees: the simulator's state (`SceneObserver`), or the perception camera's frames
(`CameraObserver`), mapped to the planner's observation dict."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from src.envs.arm.motion import NAN_STATE, check_health
from src.envs.arm.perception import BOARD, UNREADABLE, BoardCamera, ColorDetector, Detection, MarkerFit
from src.envs.arm.primitives import NOT_ON_TABLE, OFF_GRID, TIPPED, gripper_holds_something, held_cube
from src.envs.arm.scene import TILT_TOL_DEG, SwapCubes, tilt_deg
from src.envs.arm.settings import check_detector
from src.task.observation import observation_dict
from src.task.world import NONE, Cell, WorldState


def planner_observation(env: SwapCubes, cells: list[Cell], held: int, gripper_full: bool) -> dict:
    """The planner's observation dict (the swap's, or the N-cube one) of the cubes' ``cells`` in the env's task."""
    ws = env.world_state
    state = WorldState(env.grid_size, tuple(cells), ws.starts, ws.goals, ws.temps, held)
    obs = observation_dict(state, spec=env.task)
    obs.pop("last_report")  # the executor's, which the env adds
    if env.task.is_swap:
        obs["gripper_full"] = gripper_full
    return obs


@dataclass
class SceneObservation:
    """The planner's observation and, when the scene cannot be encoded faithfully, why.

    ``obs`` is the task's observation dict without the report (the swap's ``{"cube_a", "cube_b", "gripper_full",
    "temp"}``, or ``{"cubes", "goals", "temps", "held"}``); ``held`` says which cube the gripper holds (its index or
    `NONE`); ``cells`` are the cubes' cells; ``failure`` is None or a reason such as ``"tipped:A"``,
    ``"off_grid:B"``, ``"nan_state"``, ``"off_table:A"`` that should end the episode.
    """

    obs: dict
    held: int
    cells: list
    failure: str | None = None
    details: dict = field(default_factory=dict)

    def world_state(self, env: SwapCubes) -> WorldState:
        """A `WorldState` with these cells and the env's start, goal and TEMP cells, for `world.expert_action`."""
        ws = env.world_state
        return WorldState(env.grid_size, tuple(self.cells), ws.starts, ws.goals, ws.temps, self.held)


class SceneObserver:
    """Maps the simulator's state to the planner's observation.

    Cubes resting on the table report the grid cell their centre rounds to. A held cube (grasp check), or one
    still moving, reports the cell it last rested on, which is what the symbolic world reports too. A cube
    off the grid, tipped onto an edge, or resting anywhere but on the table top (e.g. on the other cube) is
    reported with a reason (``failure``) so the episode can end with it. Call `reset` after ``env.reset()``.
    """

    def __init__(self, env: SwapCubes):
        self.env = env
        self._last: dict[str, Cell] = {}
        self.reset()

    def reset(self) -> None:
        ws = self.env.world_state
        self._last = dict(zip(self.env.cube_labels, ws.cubes, strict=True)) if ws is not None else {}

    def __call__(self) -> SceneObservation:
        env = self.env
        failure = check_health(env)
        held = held_cube(env)
        details = {}
        for cube_id, label in enumerate(env.cube_labels):
            pose = env.cube_pose(label)
            tilt = tilt_deg(pose.quat) if np.all(np.isfinite(pose.quat)) else np.nan
            details[label] = {"pos": pose.pos, "tilt_deg": tilt}
            if held == cube_id or failure == NAN_STATE:
                continue
            moving = np.linalg.norm(pose.lin_vel) > 0.05
            cell = env.world_to_cell(pose.pos)
            if cell is None:
                failure = failure or f"{OFF_GRID}:{label}"
            elif moving:
                continue  # in flight: keep the last resting cell
            elif not tilt < TILT_TOL_DEG:
                failure = failure or f"{TIPPED}:{label}"
            elif abs(pose.pos[2] - (env.table_top_z + env.cube_half_size)) > 0.01:
                failure = failure or f"{NOT_ON_TABLE}:{label}"
            else:
                self._last[label] = cell
        cells = [self._last.get(label) for label in env.cube_labels]
        obs = planner_observation(env, cells, held, held != NONE) if env.world_state is not None else {}
        return SceneObservation(obs=obs, held=held, cells=cells, failure=failure, details=details)


@dataclass
class CameraReading:
    """The cube cells as the camera read them (None where it could not), why not, and the detection itself."""

    cells: dict[str, Cell | None]
    gripper_full: bool
    held: int | None  # the cube the robot takes itself to hold: its fingers are closed on something after a pick
    detection: Detection

    @property
    def readable(self) -> bool:
        return self.detection.readable


class CameraObserver:
    """The cube cells of the planner's observation read from the perception camera (`src.envs.arm.perception`).

    The robot's own state is read from its joints: the gripper is full when its fingers stopped at a cube's
    width (`gripper_holds_something`), and the held cube is the one it last picked. A held cube keeps the cell
    it last rested on, as in `SceneObserver`; only the cubes on the table are looked for. TEMP and the start
    cells are what the task gives the planner. ``detector`` is built by `build_detector` from the
    ``env.perception`` config, which `ArmEnv` checked (`check_observer`).
    """

    def __init__(
        self,
        env: SwapCubes,
        detector: str = "color",
        width: int = 192,
        height: int = 192,
        checkpoint: str | None = None,
        min_confidence: float = 0.9,
        board: str = "model",
    ):
        self.env = env
        self.camera = BoardCamera(env, width, height)
        self.detector = build_detector(detector, env, self.camera.calibration, checkpoint, min_confidence)
        # board=markers: the camera's pose fitted in every frame from the board's markers (the colour detector reads
        # through it); board=model: the calibration taken from the simulator's model when the camera was built.
        self.fit = MarkerFit(env, self.camera.calibration) if board == "markers" else None
        self._last: dict[str, Cell] = {}
        self.reset()

    def reset(self) -> None:
        ws = self.env.world_state
        self._last = dict(zip(self.env.cube_labels, ws.cubes, strict=True)) if ws is not None else {}

    def read(self, last_picked: int | None) -> CameraReading:
        full = gripper_holds_something(self.env)
        held = last_picked if full else None
        labels = self.env.cube_labels
        frame = self.camera.frame()
        det = self.read_frame(frame, [x for i, x in enumerate(labels) if i != held])
        if det.readable:
            self._last.update(det.cells)
        return CameraReading(dict(self._last) if det.readable else {}, full, held, det)

    def read_frame(self, frame: np.ndarray, labels, robot: np.ndarray | None = None) -> Detection:
        """The cubes ``labels`` in ``frame``, the scene's current frame: through the pose its markers give
        (board=markers; a frame whose markers cannot be fitted is ``unreadable:board``, no cube read) or through the
        model's calibration, the robot's own body (``robot``: `BoardCamera.robot_pixels`, drawn here if not given)
        left out for a detector that reads by colour."""
        if self.fit is not None:
            calibration = self.fit(frame)
            if calibration is None:
                return Detection(problems={BOARD: UNREADABLE})
            self.detector.calibrate(calibration)
        if robot is None and self.detector.uses_robot_pixels:
            robot = self.camera.robot_pixels()
        return self.detector(frame, labels=labels, robot=robot)

    def observation(self, reading: CameraReading) -> dict:
        """The planner's observation dict from a readable ``reading``."""
        cells = [reading.cells[label] for label in self.env.cube_labels]
        held = NONE if reading.held is None else reading.held
        return planner_observation(self.env, cells, held, reading.gripper_full)


def build_detector(name: str, env: SwapCubes, calibration, checkpoint: str | None = None, min_confidence: float = 0.9):
    """The detector ``env.perception.detector`` names; ``checkpoint`` and ``min_confidence`` are the learned one's."""
    check_detector(name, checkpoint, min_confidence)
    if name == "color":
        return ColorDetector(env, calibration)
    from src.envs.arm.learned import LearnedDetector

    return LearnedDetector(env, calibration, checkpoint, min_confidence)
