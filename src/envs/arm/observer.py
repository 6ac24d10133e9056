"""What the arm's planner sees: the simulator's state (`SceneObserver`), or the perception camera's frames
(`CameraObserver`), mapped to the planner's observation dict."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from src.envs.arm.motion import NAN_STATE, check_health
from src.envs.arm.perception import BoardCamera, ColorDetector, Detection
from src.envs.arm.primitives import NOT_ON_TABLE, OFF_GRID, TIPPED, gripper_holds_something, held_cube
from src.envs.arm.scene import TILT_TOL_DEG, SwapCubes, tilt_deg
from src.envs.arm.settings import check_detector
from src.task.world import CUBE_A, CUBE_B, NONE, Cell, WorldState


@dataclass
class SceneObservation:
    """The planner's observation and, when the scene cannot be encoded faithfully, why.

    ``obs`` is ``{"cube_a": (x, y), "cube_b": (x, y), "gripper_full": bool, "temp": (x, y)}``; ``held`` says
    which cube the gripper holds (`CUBE_A`/`CUBE_B`/`NONE`); ``failure`` is None or a reason such as
    ``"tipped:A"``, ``"off_grid:B"``, ``"nan_state"``, ``"off_table:A"`` that should end the episode.
    """

    obs: dict
    held: int
    failure: str | None = None
    details: dict = field(default_factory=dict)

    @property
    def vector(self) -> tuple[int, ...]:
        """The 7 integers of `src.task.world.OBS_FIELDS`."""
        o = self.obs
        return (*o["cube_a"], *o["cube_b"], int(o["gripper_full"]), *o["temp"])

    def world_state(self, env: SwapCubes) -> WorldState:
        """A `WorldState` with this observation and the env's start/TEMP cells, for `world.expert_action`."""
        ws = env.world_state
        return WorldState(
            grid_size=env.grid_size,
            a=self.obs["cube_a"],
            b=self.obs["cube_b"],
            temp=ws.temp,
            a0=ws.a0,
            b0=ws.b0,
            held=self.held,
        )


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
        self._last = {"A": ws.a, "B": ws.b} if ws is not None else {}

    def __call__(self) -> SceneObservation:
        env = self.env
        failure = check_health(env)
        held = held_cube(env)
        details = {}
        for label, cube_id in (("A", CUBE_A), ("B", CUBE_B)):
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
        ws = env.world_state
        obs = {
            "cube_a": self._last.get("A"),
            "cube_b": self._last.get("B"),
            "gripper_full": held != NONE,
            "temp": ws.temp if ws is not None else None,
        }
        return SceneObservation(obs=obs, held=held, failure=failure, details=details)


@dataclass
class CameraReading:
    """The cube cells as the camera read them (None where it could not), why not, and the detection itself."""

    cells: dict[str, Cell | None]
    gripper_full: bool
    held: str | None  # the cube the robot takes itself to hold: its fingers are closed on something after a pick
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
    ):
        self.env = env
        self.camera = BoardCamera(env, width, height)
        self.detector = build_detector(detector, env, self.camera.calibration, checkpoint, min_confidence)
        self._last: dict[str, Cell] = {}
        self.reset()

    def reset(self) -> None:
        ws = self.env.world_state
        self._last = {"A": ws.a, "B": ws.b} if ws is not None else {}

    def read(self, last_picked: str | None) -> CameraReading:
        full = gripper_holds_something(self.env)
        held = last_picked if full else None
        det = self.detector(self.camera.frame(), labels=[x for x in ("A", "B") if x != held])
        if det.readable:
            self._last.update(det.cells)
        return CameraReading(dict(self._last) if det.readable else {}, full, held, det)

    def observation(self, reading: CameraReading) -> dict:
        """The planner's observation dict from a readable ``reading``."""
        ws = self.env.world_state
        return {
            "cube_a": reading.cells["A"],
            "cube_b": reading.cells["B"],
            "gripper_full": reading.gripper_full,
            "temp": ws.temp,
        }


def build_detector(name: str, env: SwapCubes, calibration, checkpoint: str | None = None, min_confidence: float = 0.9):
    """The detector ``env.perception.detector`` names; ``checkpoint`` and ``min_confidence`` are the learned one's."""
    check_detector(name, checkpoint, min_confidence)
    if name == "color":
        return ColorDetector(env, calibration)
    from src.envs.arm.learned import LearnedDetector

    return LearnedDetector(env, calibration, checkpoint, min_confidence)
