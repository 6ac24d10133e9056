"""`ArmEnv`: the robosuite arm behind the same `Env` contract as the grid world.

A decision runs as a motion primitive (`src.envs.arm.primitives`), the scene is read back into the planner's
observation (`src.envs.arm.observer`), and failures and disturbances are drawn from the episode's generator
with the rates of `FailureModel`, as the grid world draws them.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from src.envs.arm import SUPPORTED_ROBOTS
from src.envs.arm.motion import NAN_STATE, OFF_TABLE
from src.envs.arm.observer import CameraObserver, SceneObservation, SceneObserver
from src.envs.arm.perception import FrameRandomizer, Randomization
from src.envs.arm.primitives import PRECONDITION_FAILURES, execute_action, retract
from src.envs.arm.scene import GRIPPER_FOR, SwapCubes
from src.envs.arm.settings import check_observer, filmed_episodes
from src.envs.base import EnvConfigError, StepInfo
from src.task import world
from src.task.decision import Decision
from src.task.events import Event
from src.task.observation import REPORT_KEY, report_of
from src.task.spec import TaskSpec, as_spec
from src.task.world import FailureModel, WorldState

log = logging.getLogger(__name__)


def build_scene(
    robot: str,
    grid_size: int,
    cell_size: float,
    grid_origin=None,
    gripper: str = "default",
    controller: str = "BASIC",
    control_freq: int = 20,
    horizon: int = 100_000,
    offscreen: bool = False,
    render_device: int | None = None,
    task: TaskSpec | None = None,
    fiducials: bool = False,
    distractors: int = 0,
    seed: int | None = None,
) -> SwapCubes:
    """The robosuite ``SwapCubes`` scene; a robot robosuite does not know, or a grid off the table or out of
    the arm's reach, raises `EnvConfigError` before anything is simulated. ``seed`` fixes its resets (robosuite's
    joint noise included), for a scene whose arm must start where it did in another process."""
    import robosuite  # SwapCubes is registered with robosuite.make by being defined (imported above)

    if robot not in robosuite.ALL_ROBOTS:
        raise EnvConfigError(
            f"env.robot={robot!r} is not a robosuite robot; the supported robots: {', '.join(SUPPORTED_ROBOTS)} "
            f"(robosuite also builds {', '.join(sorted(set(robosuite.ALL_ROBOTS) - set(SUPPORTED_ROBOTS)))})"
        )
    kwargs = dict(
        robots=robot,
        controller_configs=robosuite.load_composite_controller_config(controller=controller),
        control_freq=control_freq,
        horizon=horizon,
        grid_size=grid_size,
        cell_size=cell_size,
        has_offscreen_renderer=offscreen,
    )
    if fiducials:  # only then: the scene without them renders as it always has
        kwargs["fiducials"] = True
    if distractors:
        kwargs["distractors"] = distractors
    if seed is not None:
        kwargs["seed"] = seed
    if task is not None and not task.is_swap:
        kwargs["task"] = task.settings()
    if render_device is not None:  # the GPU that renders offscreen frames (EGL); robosuite's own choice otherwise
        if isinstance(render_device, bool) or not isinstance(render_device, int) or render_device < 0:
            raise EnvConfigError(
                f"env.render_device={render_device!r} is not allowed; give a GPU index >= 0, or null for robosuite's own"
            )
        kwargs["render_gpu_device_id"] = render_device
    if grid_origin is not None:
        kwargs["grid_origin"] = tuple(grid_origin)
    if gripper in (None, "default"):
        gripper = GRIPPER_FOR.get(robot, "default")
    if gripper != "default":
        kwargs["gripper_types"] = gripper
    return robosuite.make("SwapCubes", **kwargs)


def _entropy(seed):
    return list(seed) if isinstance(seed, list | tuple) else seed


class ArmEnv:
    """The cubes task on a robosuite arm (an `Env`): the swap, or ``task`` (a permute task of one cube count).
    Keyword arguments are the ``env=robosuite`` config's.

    ``reset(seed)`` lays out the episode that `GridWorld.reset(seed)` lays out. ``step`` returns the grid's
    `StepInfo`, with the primitive in ``extras`` (name, wall and simulated seconds, why it failed) and an
    ``abort`` reason when the scene can no longer be read as a grid state (a tipped or lost cube, NaN physics,
    a simulator error).
    """

    name = "robosuite"

    def __init__(
        self,
        robot: str = "Panda",
        grid_size: int = 10,
        cell_size: float = 0.04,
        grid_origin=None,
        gripper: str = "default",
        controller: str = "BASIC",
        control_freq: int = 20,
        horizon: int = 100_000,
        camera: str = "frontview",
        video: dict | None = None,
        failures: FailureModel | None = None,
        render_device: int | None = None,
        observer: str = "state",
        perception: dict | None = None,
        task=None,
    ):
        check_observer(observer, perception)
        self.filmed = filmed_episodes(video)
        self.task = as_spec(task)
        perception = dict(perception or {})
        self.looks = perception.pop("looks", 3)
        randomise = bool(perception.pop("randomise", False)) and observer == "camera"
        robot_paint = float(perception.pop("robot_paint", 0.0))  # the randomiser's (checked: only with randomise)
        self.video = dict(video or {})
        self.observer_kind = observer
        self.detector_kind = perception.get("detector", "color") if observer == "camera" else None
        # Where the camera's pose comes from, and the distractors in view (the summary's condition).
        self.board_kind = perception.get("board", "model") if observer == "camera" else None
        self.distractors = perception.get("distractors", 0) if observer == "camera" else 0
        self.camera = camera
        self.robot = robot
        self.grid_size = int(grid_size)
        self.scene = build_scene(
            robot,
            self.grid_size,
            cell_size,
            grid_origin,
            gripper,
            controller,
            control_freq,
            horizon,
            offscreen=bool(self.filmed) or observer == "camera",
            render_device=render_device,
            task=self.task,
            fiducials=observer == "camera" and perception.get("board") == "markers",
            distractors=perception.pop("distractors", 0) if observer == "camera" else 0,
        )
        self.observer = SceneObserver(self.scene)
        # With the camera the planner's cells come from frames; the scene observer stays the truth that the expert,
        # the primitives and the perception error count read.
        self.camera_observer = CameraObserver(self.scene, **perception) if observer == "camera" else None
        # env/view=randomised: each episode under its own draw of the randomiser.
        self.randomizer = FrameRandomizer(self.scene, Randomization(robot_paint=robot_paint)) if randomise else None
        self._seen_by_camera: dict | None = None
        self.detection = None  # the camera's last detection, for the video's overlay
        self._video_calibration: dict = {}
        self.failures = failures or FailureModel()
        self.rng = np.random.default_rng()
        self._seen: SceneObservation | None = None
        self._steps, self._decision, self._last, self._unrecovered = 0, "-", "start", []

    @property
    def randomised(self) -> bool:
        """Whether each episode draws its own view (the summary's condition)."""
        return self.randomizer is not None

    @property
    def robot_paint(self) -> float:
        """The share of the robot's parts each episode's view paints in the cubes' colours (the summary's condition)."""
        return self.randomizer.spread.robot_paint if self.randomizer is not None else 0.0

    @property
    def state(self) -> WorldState:
        """The observed cells, the grasp check's held cube, and the episode's start and TEMP cells."""
        return self._seen.world_state(self.scene)

    def reset(self, seed=None) -> dict:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
            # robosuite's joint-noise draws get a child stream of the same seed: the episode is the same in any
            # process, and the failure draws stay those of the episode's own generator.
            self.scene.rng = np.random.default_rng(np.random.SeedSequence(_entropy(seed)).spawn(1)[0])
        start = world.sample_initial_state(self.task, self.grid_size, self.rng)
        self.scene.reset_to_state(start)
        if self.scene.distractors or self.randomizer is not None:
            # From a stream of their own: the episode's other draws stay as they were.
            stream = (
                np.random.SeedSequence(_entropy(seed)).spawn(2)[1] if seed is not None else self.rng.integers(2**63)
            )
            if self.randomizer is not None:  # the distractors moved too
                self.randomizer.apply(np.random.default_rng(stream))
            else:
                self.scene.place_distractors(np.random.default_rng(stream))
        self.observer.reset()
        self._steps, self._decision, self._last, self._unrecovered = 0, "-", "start", []
        self._seen = self.observer()
        self._report = Event.OK
        self._last_picked, self._perception, self._blind = None, [], None
        if self.camera_observer is not None:
            self.camera_observer.reset()
            # Until the camera reads the board: the start layout, which the task gives the planner.
            self._seen_by_camera = dict(self._seen.obs)
            self._blind = self._look()
        return self._obs()

    def _obs(self) -> dict:
        """What the planner is given: the observer's cells and gripper, and the executor's report."""
        seen = self._seen_by_camera if self.camera_observer is not None else self._seen.obs
        return {**seen, REPORT_KEY: self._report.label}

    def _look(self) -> str | None:
        """Reads the board through the camera, retracting the arm between tries, at most ``looks`` times. Returns
        why it could not read it (the episode then ends), else None. Each observation's record (tries, whether
        it differs from the state, what could not be read) goes to the next step's ``extras["perception"]``."""
        looks, record = 0, {}
        while True:
            looks += 1
            reading = self.camera_observer.read(self._last_picked)
            if reading.readable or looks >= self.looks:
                break
            retracted = retract(self.scene, holding=reading.gripper_full)
            if retracted.reason.startswith((NAN_STATE, OFF_TABLE)):
                self._perception.append({"looks": looks, "error": False, "unread": reading.detection.why()})
                return f"physics:{retracted.reason}"
            if not retracted.success:
                # Short of the retract pose (Baxter, holding a cube top-down, stops 1-20 cm short): what matters is
                # whether the camera now sees the board, so it looks again.
                record["retract"] = retracted.reason.split(" ")[0]
        self._seen = self.observer()  # the truth, after any retract
        self.detection = reading.detection
        record = {"looks": looks, "error": False, **record}
        if not reading.readable:
            record["unread"] = reading.detection.why()
            self._perception.append(record)
            return f"perception:{reading.detection.why()}"
        self._seen_by_camera = self.camera_observer.observation(reading)
        truth = self._seen.obs
        keys = ("cube_a", "cube_b", "gripper_full") if self.task.is_swap else ("cubes", "held")
        wrong = [k for k in keys if self._seen_by_camera[k] != truth[k]]
        record["error"] = bool(wrong)
        if wrong:  # what the camera gave, beside the state's
            record["wrong"] = {k: [self._seen_by_camera[k], truth[k]] for k in wrong}
        self._perception.append(record)
        return None

    def caption(self) -> list[str]:
        """What a video frame says: the decision being executed and the last event, recoveries included; with
        the camera observer, what it read."""
        lines = [f"step {self._steps}: {self._decision}", f"last event: {self._last}"]
        if self.camera_observer is not None and self.detection is not None:
            read = self.detection.why() or ", ".join(f"{k} {v}" for k, v in sorted(self.detection.cells.items()))
            lines.append(f"camera: {read}")
        return lines

    def overlay(self, frame):
        """The camera observer's cells drawn on a video frame: a ring in the cube's colour on the cell the planner
        was given, crossed out in black where it is not the cube's true cell."""
        if self.camera_observer is None or self._seen_by_camera is None:
            return frame
        import cv2

        from src.envs.arm.perception import Calibration

        h, w = frame.shape[:2]
        if (w, h) not in self._video_calibration:  # the video camera is fixed: once per frame size
            self._video_calibration[(w, h)] = Calibration.of_camera(self.scene.sim, self.camera, w, h)
        calibration = self._video_calibration[(w, h)]
        radius = max(3, int(0.012 * w))
        from src.envs.arm.scene import CUBE_RGBA

        given = self._given_cells(self._seen_by_camera)
        truth = self._given_cells(self._seen.obs)
        for i, label in enumerate(self.scene.cube_labels):
            colour = tuple(int(255 * c) for c in CUBE_RGBA[label][:3])
            cell = given[i]
            centre = self.scene.cell_to_world(cell)
            centre[2] = self.scene.table_top_z + 2 * self.scene.cube_half_size  # on the cube's top
            u, v = (int(round(x)) for x in calibration.project([centre])[0])
            cv2.circle(frame, (u, v), radius, colour, max(1, radius // 3), cv2.LINE_AA)
            if cell != truth[i]:
                cv2.line(frame, (u - radius, v - radius), (u + radius, v + radius), (0, 0, 0), 2, cv2.LINE_AA)
                cv2.line(frame, (u - radius, v + radius), (u + radius, v - radius), (0, 0, 0), 2, cv2.LINE_AA)
        return frame

    def _given_cells(self, obs: dict) -> list:
        """The cubes' cells in an observation dict, in cube order."""
        return [obs["cube_a"], obs["cube_b"]] if self.task.is_swap else list(obs["cubes"])

    def _note(self, event: Event, disturbed: bool) -> None:
        if event in (Event.PICK_SLIP, Event.MISPLACE):
            self._unrecovered.append(event.label)
            self._last = f"{event.label.upper().replace('_', ' ')} (injected)"
        elif event == Event.OK and self._unrecovered and self._decision.startswith("Place"):
            self._last = f"recovered from {', '.join(self._unrecovered)}"
            self._unrecovered = []
        else:
            self._last = event.label
        if disturbed:
            self._last += "; a cube was moved"

    def step(self, decision: Decision) -> tuple[dict, StepInfo]:
        self._steps += 1
        self._decision = str(decision)
        if self._blind is not None:  # the first observation could not be read
            return self._obs(), StepInfo(event=Event.OK, abort=self._blind, extras=self._perception_extras())
        if decision.action_id == world.END:
            self._report = Event.OK
            return self._obs(), StepInfo(event=Event.OK, done=True, success=self.scene.is_solved())
        try:
            return self._execute(decision)
        except Exception as exc:  # a simulator error ends this episode, not the evaluation; the log keeps it
            log.exception("step %s crashed", decision)
            self._report = report_of(Event.PHYSICAL_FAILURE, decision.action_id)
            return self._obs(), StepInfo(event=Event.PHYSICAL_FAILURE, abort=f"error:{type(exc).__name__}")

    def _execute(self, decision: Decision) -> tuple[dict, StepInfo]:
        """The primitive, the scene read back, and maybe a disturbance."""
        t0 = time.perf_counter()
        outcome = execute_action(
            self.scene, decision.action_id, decision.place, failures=self.failures, rng=self.rng, state=self.state
        )
        if world.is_pick(decision.action_id) and outcome.reason not in PRECONDITION_FAILURES:
            # What the robot knows of its own actions: the cube it last closed its fingers on.
            self._last_picked = int(world.picked_cube(decision.action_id))
        extras = {
            "primitive": "place" if decision.action_id == world.PLACE else "pick",
            "wall_s": time.perf_counter() - t0,
            "sim_s": outcome.steps / self.scene.control_freq,
            "reason": outcome.reason,
        }
        if outcome.injected is not None:
            event = outcome.injected
        elif outcome.success:
            event = Event.OK
        else:
            event = Event.INVALID if outcome.reason in PRECONDITION_FAILURES else Event.PHYSICAL_FAILURE
        abort = f"physics:{outcome.reason}" if outcome.reason.startswith((NAN_STATE, OFF_TABLE)) else None
        self._seen = self.observer()
        if abort is None and self._seen.failure:
            abort = f"scene:{self._seen.failure}"
        disturbed = False
        if abort is None:
            disturbed = self._disturb()
        if abort is None and self.camera_observer is not None:
            abort = self._look()
        self._note(event, disturbed)
        self._report = report_of(event, decision.action_id)
        return self._obs(), StepInfo(
            event=event, disturbed=disturbed, abort=abort, extras={**extras, **self._perception_extras()}
        )

    def _perception_extras(self) -> dict:
        """The records of the camera's observations since the last step (the first step's include reset's)."""
        if self.camera_observer is None:
            return {}
        records, self._perception = self._perception, []
        return {"perception": records}

    def _disturb(self) -> bool:
        """`world.disturb` on the observed state; a moved cube is lifted to its new cell at rest."""
        before = self.state
        after, moved = world.disturb(before, self.rng, self.failures)
        if moved:  # one cube, or with goal disturbances maybe several (together: one may go where another was)
            moves = zip(range(before.n), after.cubes, before.cubes, strict=True)
            self.scene.move_cubes({cube: (cell, (0.0, 0.0), 0.0) for cube, cell, was in moves if cell != was})
            self._seen = self.observer()
        return moved

    def close(self) -> None:
        self.scene.close()
