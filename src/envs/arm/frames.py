"""Rendered frames of the board labelled by the simulator: the learned detector's data (docs/perception.md, "The
learned detector"). `random_layout` is also how `bench.perception` lays out the frames it measures detectors on.

A frame is a random layout (distinct cells for the ``cubes`` cubes, the key-cell markers at a random episode's start
cells, a cube on its own marker half the time; each cube turned and nudged within its cell as a placed cube rests)
rendered by the perception camera, the board's markers and the distractors in view. Some frames are randomised
(`FrameRandomizer`: lights, the camera's pose, the cubes' and board's colours, the distractors' places); in some the
arm stands over the board in one of a set of poses its own controller reached; in some one cube is out of view, as
when the gripper holds it. What is stored is the board seen from above (`board_view`) through the camera's true
pose, which the detector gets from the markers. A cube's label is its cell's index (``x * grid_size + y``), or
`hidden_label` when it is on no cell or less than `VISIBLE_MIN` of what the camera sees of it with the arm away is
still in view (from MuJoCo's segmentation render): a cube the camera cannot read.

`render_frames` is seeded, and splits its work into fixed chunks of `CHUNK` frames, each with its own seed, so that
its output does not depend on how many processes render them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

# A cube is readable while this share of its pixels (with the arm away) is in view: the colour detector's
# ``min_area`` (`ColorDetector`).
VISIBLE_MIN = 0.6
CHUNK = 100  # frames per seeded chunk
ARM_POSES = 16  # arm poses over the board, reached once per process (the same in every process)
ARM_POSE_SEED = 7
JOINT_JITTER = 0.05  # rad, added to a stored pose's joints in each frame
# Part of the frames' settings (and so of their cache key): raised whenever the same settings and seed come to
# render other frames. 2: the arm starts from a seeded reset in every process (it started from robosuite's unseeded
# joint noise, so the arm's poses differed between processes). 3: the board seen from above, markers and distractors
# in view, any number of cubes. 4: a permute task's start-cell markers mixed halfway to white.
FRAMES_VERSION = 4


@dataclass(frozen=True)
class FrameSpec:
    """What determines a set of frames (with ``n`` and the seed): the scene and how the frames vary."""

    robot: str = "Panda"
    grid_size: int = 10
    cell_size: float = 0.04
    cubes: int = 2  # on the table: A, B, ... (`CUBE_LABELS`), each its own colour
    distractors: int = 6  # boxes in the cubes' colours off the board (`SwapCubes.place_distractors`)
    render_size: int = 192  # the camera observer's frame (env.perception.width / height)
    cell_px: int = 8  # the stored board view (`board_view`): pixels per cell
    margin: int = 1  # cells of table around the board in the view
    randomized_p: float = 0.5  # share of frames under `FrameRandomizer`
    arm_p: float = 0.3  # share of frames with the arm over the board
    lifted_p: float = 0.1  # share of frames with one cube out of view (as when the gripper holds it), labelled hidden
    nudge: float = 0.004  # m: a cube's offset from its cell's centre, per axis
    turn_deg: float = 45.0  # a cube's yaw

    def settings(self) -> dict:
        return asdict(self)

    @property
    def labels(self) -> tuple[str, ...]:
        from src.envs.arm.scene import CUBE_LABELS

        return CUBE_LABELS[: self.cubes]


def hidden_label(grid_size: int) -> int:
    """The label of a cube the camera cannot read."""
    return grid_size * grid_size


def layout_task(cubes: int):
    """The task whose episodes a layout of ``cubes`` cubes draws its key cells from: the swap for two."""
    from src.task.spec import TaskSpec

    return TaskSpec() if cubes == 2 else TaskSpec("permute", (cubes,), "derangement")


def random_layout(rng: np.random.Generator, n: int, cubes: int = 2):
    """(start state, the cubes' cells): the key cells of a random episode of ``cubes`` cubes, and distinct cells for
    the cubes, each its own start cell half the time."""
    from src.task.world import sample_initial_state

    start = sample_initial_state(layout_task(cubes), n, rng)
    drawn = [(int(c) // n, int(c) % n) for c in rng.choice(n * n, cubes, replace=False)]
    cells: list = []
    for k in range(cubes):
        own = rng.random() < 0.5 and start.starts[k] not in cells
        cells.append(start.starts[k] if own else next(c for c in drawn[k:] + drawn if c not in cells))
    return start, tuple(cells)


def joint_positions(scene, joints) -> np.ndarray:
    return np.array([scene.sim.data.get_joint_qpos(j) for j in joints], dtype=float)


def set_joint_positions(scene, joints, q: np.ndarray) -> None:
    """Put the arm's ``joints`` at ``q`` (no physics step: the cubes stay where they are)."""
    for j, v in zip(joints, q, strict=True):
        scene.sim.data.set_joint_qpos(j, v)
    scene.sim.forward()


def arm_poses_over_board(scene, joints, count: int = ARM_POSES, seed: int = ARM_POSE_SEED) -> list[np.ndarray]:
    """Joint positions of the hand over random cells, between 3 and 20 cm above the cubes' tops, reached by the arm's
    controller from where it stands (poses it could not reach are skipped). The arm is left at the last pose."""
    from src.envs.arm.motion import Abort, Driver

    rng = np.random.default_rng(seed)
    n, top = scene.grid_size, scene.table_top_z + 2 * scene.cube_half_size
    poses = []
    for _ in range(count):
        cell = (int(rng.integers(n)), int(rng.integers(n)))
        target = np.r_[scene.cell_to_world(cell)[:2] + rng.uniform(-0.02, 0.02, 2), top + rng.uniform(0.03, 0.2)]
        drv = Driver(scene, 300)
        try:
            drv.move(target, drv.sp_rot, tol="transit", name="pose")
        except Abort:
            pass
        if scene.world_to_cell(drv.eef_pos) is not None:  # over the board
            poses.append(joint_positions(scene, joints))
    return poses


def is_hidden(alone: int, seen: int) -> bool:
    """A cube the camera cannot read: nothing of it in view with the arm away, or less than `VISIBLE_MIN` of that."""
    return alone == 0 or seen < VISIBLE_MIN * alone


def scene_key(spec: FrameSpec) -> tuple:
    """What a `FrameRenderer`'s scene depends on; the rest of a spec is how its frames vary."""
    return spec.robot, spec.grid_size, spec.cell_size, spec.cubes, spec.distractors, spec.render_size


class FrameRenderer:
    """One offscreen scene that renders labelled frames of the `FrameSpec`\ s with its `scene_key`.

    A process renders with one scene at a time: robosuite's offscreen contexts do not make themselves current, so a
    second scene's frames in the same process can come from the first one's camera (measured: a chunk of Baxter
    frames that showed the floor).
    """

    def __init__(self, spec: FrameSpec):
        from src.envs.arm import primitives as P
        from src.envs.arm.env import build_scene
        from src.envs.arm.perception import BoardCamera, FrameRandomizer

        # Seeded: the arm's start (robosuite's joint noise at reset), and so its poses over the board, are the same in
        # every process.
        self.scene = build_scene(
            spec.robot,
            spec.grid_size,
            spec.cell_size,
            offscreen=True,
            task=layout_task(spec.cubes),
            fiducials=True,
            distractors=spec.distractors,
            seed=ARM_POSE_SEED,
        )
        self.scene.reset()
        P.retract(self.scene)
        self.camera = BoardCamera(self.scene, spec.render_size, spec.render_size)
        self.randomizer = FrameRandomizer(self.scene)
        self.labels = spec.labels
        self.joints = list(self.scene.robots[0].robot_joints)
        # Every frame starts from this state, so that a frame does not depend on what the scene rendered before.
        self.rest = np.array(self.scene.sim.data.qpos), np.array(self.scene.sim.data.qvel)
        self.key = scene_key(spec)
        self._poses: list[np.ndarray] | None = None  # recorded when a spec first asks for the arm in view

    @property
    def poses(self) -> list[np.ndarray]:
        if self._poses is None:
            self._poses = self._arm_poses()
        return self._poses

    def _restore(self) -> None:
        qpos, qvel = self.rest
        self.scene.sim.data.qpos[:] = qpos
        self.scene.sim.data.qvel[:] = qvel
        self.scene.sim.forward()

    def close(self) -> None:
        self.scene.close()

    def _arm_poses(self) -> list[np.ndarray]:
        self._restore()  # from the state every frame starts from, whatever the last frame left
        poses = arm_poses_over_board(self.scene, self.joints)
        self._restore()
        return poses

    def _seen(self) -> dict[str, int]:
        return self.camera.cube_pixels(self.labels)

    @staticmethod
    def _placement(spec: FrameSpec, cell, rng: np.random.Generator) -> tuple:
        offset = rng.uniform(-spec.nudge, spec.nudge, 2)
        return cell, offset, rng.uniform(-spec.turn_deg, spec.turn_deg)

    def render(self, spec: FrameSpec, n: int, seed) -> dict[str, np.ndarray]:
        """``n`` frames of ``spec`` (of this renderer's `scene_key`) from ``seed``: board views (n, side, side, 3)
        uint8 (`board_view`), labels (n, cubes) int16 (A, B, ...), randomized and arm (n,) bool, lifted (n,) int8 (the
        cube out of view, its index; -1: none)."""
        from src.envs.arm.perception import Calibration, board_view
        from src.envs.arm.scene import PERCEPTION_CAMERA

        if scene_key(spec) != self.key:
            raise ValueError(f"this renderer's scene is {self.key}, not {scene_key(spec)}")
        s, scene = spec, self.scene
        rng = np.random.default_rng(seed)
        side = (s.grid_size + 2 * s.margin) * s.cell_px
        images = np.zeros((n, side, side, 3), np.uint8)
        labels = np.zeros((n, s.cubes), np.int16)
        randomized = rng.random(n) < s.randomized_p
        arm = rng.random(n) < s.arm_p
        lifted = np.where(rng.random(n) < s.lifted_p, rng.integers(0, s.cubes, n), -1)  # the cube out of view, or -1
        poses = self.poses if arm.any() else []
        arm &= bool(poses)
        for i in range(n):
            self._restore()
            start, cells = random_layout(rng, s.grid_size, s.cubes)
            scene.mark_key_cells(start)
            # All at once: A's cell may be where B rests in the state every frame starts from (`move_cubes`).
            scene.move_cubes(
                {label: self._placement(s, cell, rng) for label, cell in zip(self.labels, cells, strict=True)}
            )
            if lifted[i] >= 0:  # far off the table, under the floor: nothing of it in view, and on no cell
                obj = scene.cube_object(self.labels[lifted[i]])
                scene.sim.data.set_joint_qpos(obj.joints[0], np.array([5.0, 5.0, -1.0, 1.0, 0.0, 0.0, 0.0]))
                scene.sim.forward()
            if randomized[i]:
                self.randomizer.apply(rng)  # the distractors moved too
            else:
                self.randomizer.restore()
                if s.distractors:  # `restore` leaves them where the last frame put them: somewhere of this frame's own
                    scene.place_distractors(rng)
            pose = poses[int(rng.integers(len(poses)))] if poses else None
            jitter = rng.uniform(-JOINT_JITTER, JOINT_JITTER, len(self.joints))
            if arm[i]:  # the arm is away (`_restore`): what the camera sees of each cube without it
                alone = self._seen()
                set_joint_positions(scene, self.joints, pose + jitter)
                seen = self._seen()
            # The camera's true pose (the randomiser may have moved it): the markers' fit is the detector's estimate.
            truth = Calibration.of_camera(scene.sim, PERCEPTION_CAMERA, s.render_size, s.render_size)
            images[i] = board_view(self.camera.frame(), truth, scene, s.cell_px, s.margin)
            for k, label in enumerate(self.labels):
                cell = scene.world_to_cell(scene.cube_pose(label).pos)
                hidden = arm[i] and is_hidden(alone[label], seen[label])
                labels[i, k] = hidden_label(s.grid_size) if hidden or cell is None else cell[0] * s.grid_size + cell[1]
        self.randomizer.restore()
        return {
            "images": images,
            "labels": labels,
            "randomized": randomized,
            "arm": arm,
            "lifted": lifted.astype(np.int8),
        }


_RENDERER: FrameRenderer | None = None  # this process's one scene (see `FrameRenderer`)


def _renderer(spec: FrameSpec) -> FrameRenderer:
    global _RENDERER
    if _RENDERER is None or _RENDERER.key != scene_key(spec):
        close_renderers()
        _RENDERER = FrameRenderer(spec)
    return _RENDERER


def _render_chunk(job) -> dict[str, np.ndarray]:
    spec, n, seed = job
    return _renderer(spec).render(spec, n, seed)


def close_renderers() -> None:
    """Close the scene this process keeps for `render_frames`."""
    global _RENDERER
    if _RENDERER is not None:
        _RENDERER.close()
        _RENDERER = None


def render_frames(specs: list[FrameSpec], n: int, seed, workers: int = 1, chunk: int = CHUNK) -> dict[str, np.ndarray]:
    """``n`` labelled frames from ``seed`` (an int or a list of ints), chunk k of ``chunk`` frames from
    ``specs[k % len(specs)]``, in ``workers`` processes; the same arrays for any number of workers.

    The chunks of one spec are rendered together, by processes that hold its scene alone (`FrameRenderer`): here,
    or in a pool of ``workers`` started for that spec.
    """
    import multiprocessing as mp

    entropy = list(seed) if isinstance(seed, list | tuple) else [seed]
    counts = [min(chunk, n - start) for start in range(0, n, chunk)]
    jobs = [(specs[k % len(specs)], c, np.random.SeedSequence([*entropy, k])) for k, c in enumerate(counts)]
    parts: dict[int, dict] = {}
    for s in range(len(specs)):
        mine = list(range(s, len(jobs), len(specs)))
        if workers <= 1 or len(mine) == 1:
            parts.update((k, _render_chunk(jobs[k])) for k in mine)  # the scene stays open until `close_renderers`
        else:
            # spawn: a forked MuJoCo/EGL context is not safe to use in the child.
            with mp.get_context("spawn").Pool(min(workers, len(mine))) as pool:
                parts.update(zip(mine, pool.map(_render_chunk, [jobs[k] for k in mine], chunksize=1), strict=True))
    ordered = [parts[k] for k in range(len(jobs))]
    out = {key: np.concatenate([p[key] for p in ordered]) for key in ordered[0]}
    out["robot"] = np.concatenate([np.full(c, specs[k % len(specs)].robot) for k, c in enumerate(counts)])
    return out


class FrameSource:
    """The frames the learned encoder trains on (``data.source`` of ``train_perception.py``): `render_frames` of
    one `FrameSpec` per robot. ``source(n, seed, randomized_p=..., arm_p=...)`` gives a split's arrays;
    `settings` is what determines them (the cache key), ``workers`` is not."""

    def __init__(self, robots=("Panda",), workers: int = 1, **spec):
        self.robots = [str(r) for r in robots]
        self.spec = FrameSpec(**spec)
        self.workers = int(workers)

    def close(self) -> None:
        close_renderers()

    def settings(self) -> dict:
        settings = self.spec.settings()
        settings.pop("robot")
        return {"robots": self.robots, **settings, "version": FRAMES_VERSION}

    def __call__(self, n: int, seed, **mix) -> dict[str, np.ndarray]:
        from dataclasses import replace

        specs = [replace(self.spec, robot=r, **mix) for r in self.robots]
        return render_frames(specs, n, seed, self.workers)
