"""What the arm's planner sees: the simulator's state mapped to the planner's observation dict."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from src.envs.arm.motion import NAN_STATE, check_health
from src.envs.arm.primitives import NOT_ON_TABLE, OFF_GRID, TIPPED, held_cube
from src.envs.arm.scene import TILT_TOL_DEG, SwapCubes, tilt_deg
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
