"""Per-frame accuracy of the camera observer's detector, and its time per observation:
``python -m bench.perception [--robot Panda] [--cubes 2] [--frames 2000] [--appearance 500] [--occluded 200] [--seed 1]
[--detector color [learned --checkpoint <train_perception.py best.ckpt>]] [--board model|markers]``.

Frames are random layouts: distinct cells for the ``--cubes`` cubes (2, the swap's A and B, to 5), the key-cell markers
at a random episode's start cells (a cube on its own marker half the time). They are rendered by the perception camera
with the arm retracted (``nominal``), again under `FrameRandomizer` (``randomised``: lights, the camera's pose, cube and
board colours; ``randomised_camera_fixed``: the same but the camera's pose; ``camera_pose``: the camera's pose alone),
with ``--distractors N`` boxes in the cubes' colours moved about the table off the board (``distractors``; they stand in
every other condition's frames too, where the randomiser moves them), with the arm's hand between the camera and one
cube (``occluded``: that cube must be reported, never given a wrong cell), and with the arm standing over the board in
the poses the learned detector's frames use (``arm_in_view``: a cube is hidden when the simulator's segmentation says
so; a cube reported counts as right only when it is hidden, and one in view must be read), and the same with
``--painted-arm N`` frames of the robot's parts painted in the cubes' colours (``painted_arm``, ``--robot-paint`` of
them). A frame is right when every cube's cell is; ``unread`` frames are reported, ``wrong`` ones are not.
The layouts come from ``--seed`` (the tests use seed 0). ``--board markers`` draws the board's ArUco markers and fits
the camera's pose from them in every frame (a frame they do not fit is unread). Several ``--detector``\ s read the same
frames, each through its own observer. docs/perception.md reports what this prints.
"""

from __future__ import annotations

import argparse
import collections
import time
from dataclasses import dataclass, field

import numpy as np


def measure(
    robot: str,
    frames: int,
    occluded: int,
    seed: int,
    verbose: bool = False,
    appearance: int = 500,
    detectors: tuple[str, ...] = ("color",),
    checkpoint: str | None = None,
    min_confidence: float = 0.9,
    board: str = "model",
    camera_pose: int = 500,
    distractors: int = 0,
    distractor_frames: int = 500,
    arm_in_view: int = 0,
    painted_arm: int = 0,
    robot_paint: float = 0.3,
    cubes: int = 2,
) -> dict:
    from src.envs.arm import primitives as P
    from src.envs.arm.env import build_scene
    from src.envs.arm.frames import layout_task, random_layout
    from src.envs.arm.motion import Abort, Driver
    from src.envs.arm.observer import CameraObserver
    from src.envs.arm.perception import FrameRandomizer, Randomization

    scene = build_scene(
        robot,
        10,
        0.04,
        offscreen=True,
        task=layout_task(cubes),
        fiducials=board == "markers",
        distractors=distractors,
        seed=seed,
    )
    labels = scene.cube_labels
    scene.reset()
    assert P.retract(scene).success
    # The camera observer's own reading of a frame: through the markers' pose (board=markers) or the model's. One
    # observer per detector, each with its own fit, on the same frames.
    observers = {
        name: CameraObserver(scene, name, checkpoint=checkpoint, min_confidence=min_confidence, board=board)
        for name in detectors
    }
    camera = next(iter(observers.values())).camera
    robot_pixels = any(o.detector.uses_robot_pixels for o in observers.values())

    def look():
        """The scene as it is, read by each detector: ({detector: (the detection, seconds detecting)}, seconds
        rendering). The renders are the frame and, for a detector that reads by colour, the robot's own pixels."""
        t0 = time.perf_counter()
        frame = camera.frame()
        robot = camera.robot_pixels() if robot_pixels else None
        rendering = time.perf_counter() - t0
        found = {}
        for name, observer in observers.items():
            t1 = time.perf_counter()
            detection = observer.read_frame(frame, labels, robot if observer.detector.uses_robot_pixels else None)
            found[name] = detection, time.perf_counter() - t1
        return found, rendering

    randomizer = FrameRandomizer(scene)
    # The same, the camera left where it was calibrated: what lights and colours alone do.
    recolour = FrameRandomizer(scene, Randomization(camera_shift=0.0, camera_turn_deg=0.0))
    # The camera's pose alone: nothing else randomised.
    still = dict(light_scale=0.0, light_shift=0.0, cube_hue=0.0, cube_saturation=0.0, cube_value=0.0, board_scale=0.0)
    knock = FrameRandomizer(scene, Randomization(**still))
    rng = np.random.default_rng(seed)
    out: dict[str, dict] = {name: {} for name in detectors}

    def tally(name, count, prepare):
        if count <= 0:
            return
        counts = {d: Counts() for d in detectors}
        render_s = 0.0
        for _ in range(count):
            start, cells = random_layout(rng, scene.grid_size, cubes)
            scene.mark_key_cells(start)
            scene.move_cubes({k: (cell, (0.0, 0.0), 0.0) for k, cell in zip(labels, cells, strict=True)})
            prepare(cells[0])
            found, rendering = look()
            render_s += rendering
            # Where the cubes rest now: the arm's moves in `hand_over` can push one.
            truth = {k: scene.world_to_cell(scene.cube_pose(k).pos) for k in labels}
            for detector, (detection, detecting) in found.items():
                c = counts[detector]
                c.detect_s += detecting
                if detection.readable:
                    c.right += detection.cells == truth
                    c.wrong += detection.cells != truth
                    if detection.cells != truth and verbose:
                        print(f"  {detector} {name}: {truth} read as {detection.cells}", flush=True)
                else:  # a cube it did name must be right
                    c.unread += 1
                    c.why[detection.why()] += 1
                    named_wrong = any(v is not None and v != truth[k] for k, v in detection.cells.items())
                    c.wrong += named_wrong
                    if named_wrong and verbose:
                        print(f"  {detector} {name}: {truth} read as {detection.cells}, {detection.why()}", flush=True)
        for detector, c in counts.items():
            out[detector][name] = c.summary(count, render_s)
            print(detector, name, out[detector][name], flush=True)

    def retracted(_):
        randomizer.restore()
        return None

    def randomised(_):
        randomizer.apply(rng)
        return None

    def recoloured(_):
        recolour.apply(rng)
        return None

    def knocked(_):
        knock.apply(rng)
        return None

    def distracted(_):
        randomizer.restore()
        scene.place_distractors(rng)
        return None

    def hand_over(a):
        randomizer.restore()
        cube, eye = scene.cell_to_world(a), camera.calibration.pos
        palm = cube + (eye - cube) * (scene.table_top_z + 0.10 - cube[2]) / (eye[2] - cube[2])
        try:
            Driver(scene, 400).move(palm - [0, 0, 0.06], Driver(scene, 1).sp_rot, tol="transit", name="hide")
        except Abort:
            pass
        return None

    tally("nominal", frames, retracted)
    tally("randomised", frames, randomised)
    tally("randomised_camera_fixed", appearance, recoloured)
    tally("camera_pose", camera_pose, knocked)
    if distractors:
        tally("distractors", distractor_frames, distracted)
    randomizer.restore()
    tally("occluded", occluded, hand_over)
    painter = FrameRandomizer(scene, Randomization(robot_paint=robot_paint))
    for name, count, paint in (("arm_in_view", arm_in_view, None), ("painted_arm", painted_arm, painter)):
        if count <= 0:
            continue
        for detector, summary in _arm_in_view(scene, look, camera, rng, count, detectors, paint).items():
            out[detector][name] = summary
            print(detector, name, summary, flush=True)
    painter.restore()
    scene.close()
    return out


@dataclass
class Counts:
    """One detector's tally over one condition's frames."""

    right: int = 0
    unread: int = 0
    wrong: int = 0
    detect_s: float = 0.0
    why: collections.Counter = field(default_factory=collections.Counter)  # what the unread frames said

    def summary(self, count: int, render_s: float, **extra) -> dict:
        """The counts, the mean render and detection milliseconds, and what the unread frames said."""
        return dict(
            frames=count,
            right=self.right,
            unread=self.unread,
            wrong=self.wrong,
            **extra,
            render_ms=1e3 * render_s / count,
            detect_ms=1e3 * self.detect_s / count,
            unread_why=dict(self.why.most_common(6)),
        )


def _arm_in_view(scene, look, camera, rng, count: int, detectors, paint=None) -> dict[str, dict]:
    """Frames with the arm standing over the board in one of the poses the learned detector's frames use
    (`src.envs.arm.frames`), its joints jittered; with ``paint`` (a `FrameRandomizer`), its parts painted in the
    cubes' colours, a new draw in each frame, nothing else randomised. The truth is the simulator's: a cube is hidden when less than
    `VISIBLE_MIN` of what the camera sees of it with the arm away is in view (segmentation render). A frame is right
    when no cube is given a cell not its own and every cube not read is truly hidden; a visible cube reported is an
    ``unread`` frame (the observer looks again), a cell not the cube's own a ``wrong`` one."""
    from src.envs.arm.frames import (
        JOINT_JITTER,
        arm_poses_over_board,
        is_hidden,
        joint_positions,
        random_layout,
        set_joint_positions,
    )

    labels = scene.cube_labels
    joints = list(scene.robots[0].robot_joints)
    away = joint_positions(scene, joints)
    poses = arm_poses_over_board(scene, joints)
    counts = {d: Counts() for d in detectors}
    hidden_cubes, render_s = 0, 0.0
    for _ in range(count):
        set_joint_positions(scene, joints, away)
        start, cells = random_layout(rng, scene.grid_size, len(labels))
        scene.mark_key_cells(start)
        scene.move_cubes({k: (cell, (0.0, 0.0), 0.0) for k, cell in zip(labels, cells, strict=True)})
        alone = camera.cube_pixels(labels)
        pose = poses[int(rng.integers(len(poses)))]
        set_joint_positions(scene, joints, pose + rng.uniform(-JOINT_JITTER, JOINT_JITTER, len(joints)))
        seen = camera.cube_pixels(labels)
        hidden = {k: is_hidden(alone[k], seen[k]) for k in labels}
        if paint is not None:
            paint.restore()
            paint.paint_robot(rng)
            scene.sim.forward()
        hidden_cubes += sum(hidden.values())
        found, rendering = look()
        render_s += rendering
        truth = {k: scene.world_to_cell(scene.cube_pose(k).pos) for k in labels}
        for detector, (detection, detecting) in found.items():
            c = counts[detector]
            c.detect_s += detecting
            given = {k: detection.cells.get(k) for k in labels}
            if any(given[k] is not None and given[k] != truth[k] for k in labels):
                c.wrong += 1
            elif all(hidden[k] for k in labels if given[k] is None):  # every cube not read is truly hidden
                c.right += 1
            else:
                c.unread += 1
                c.why[detection.why()] += 1
    set_joint_positions(scene, joints, away)
    return {d: c.summary(count, render_s, hidden_cubes=hidden_cubes) for d, c in counts.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="Panda")
    p.add_argument("--frames", type=int, default=2000)
    p.add_argument("--occluded", type=int, default=200)
    p.add_argument("--appearance", type=int, default=500, help="frames randomised in all but the camera's pose")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--cubes", type=int, default=2, choices=range(2, 6), help="on the table: A, B, ... (2: the swap)")
    p.add_argument("--verbose", action="store_true", help="print each wrong frame")
    p.add_argument("--detector", nargs="+", default=["color"], choices=["color", "learned"], help="one or both")
    p.add_argument("--checkpoint", help="the learned detector's: a train_perception.py best.ckpt or runs:/<id>")
    p.add_argument("--min-confidence", type=float, default=0.9, help="the learned detector's")
    p.add_argument("--board", default="model", choices=["model", "markers"], help="where the camera's pose comes from")
    p.add_argument("--camera-pose", type=int, default=500, help="frames with only the camera's pose randomised")
    p.add_argument("--distractors", type=int, default=0, help="boxes in the cubes' colours off the board (0: none)")
    p.add_argument("--distractor-frames", type=int, default=500, help="frames with the distractors moved about")
    p.add_argument("--arm-in-view", type=int, default=200, help="frames with the arm over the board in a stored pose")
    p.add_argument(
        "--painted-arm", type=int, default=0, help="the same, the robot's parts painted in the cubes' colours"
    )
    p.add_argument(
        "--robot-paint", type=float, default=0.3, help="the share of the robot's parts painted (env/view=cluttered's)"
    )
    args = p.parse_args(argv)
    measure(
        args.robot,
        args.frames,
        args.occluded,
        args.seed,
        args.verbose,
        args.appearance,
        tuple(dict.fromkeys(args.detector)),
        args.checkpoint,
        args.min_confidence,
        args.board,
        args.camera_pose,
        args.distractors,
        args.distractor_frames,
        args.arm_in_view,
        args.painted_arm,
        args.robot_paint,
        args.cubes,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
