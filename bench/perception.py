"""Per-frame accuracy of the camera observer's detector, and its time per observation:
``python -m bench.perception [--robot Panda] [--frames 2000] [--appearance 500] [--occluded 200] [--seed 1]
[--detector color|learned --checkpoint <train_perception.py best.ckpt>] [--board model|markers]``.

Frames are random layouts: two distinct cells for the cubes, the key-cell markers at a random episode's start
cells (a cube on its own marker half the time). They are rendered by the perception camera with the arm retracted
(``nominal``), again under `FrameRandomizer` (``randomised``: lights, the camera's pose, cube and board colours;
``randomised_camera_fixed``: the same but the camera's pose; ``camera_pose``: the camera's pose alone), with
``--distractors N`` boxes in the cubes' colours moved about the table off the board (``distractors``; they stand
in every other condition's frames too, where the randomiser moves them),
with the arm's hand between the camera and one cube (``occluded``: that cube must be reported, never given a
wrong cell), and with the arm standing over the board in the poses the learned detector's frames use
(``arm_in_view``: a cube is hidden when the simulator's segmentation says so; a cube reported counts as right only
when it is hidden, and one in view must be read). A frame is right when both cubes' cells are; ``unread`` frames are reported, ``wrong`` ones are not.
The layouts come from ``--seed`` (the tests use seed 0). ``--board markers`` draws the board's ArUco markers and fits
the camera's pose from them in every frame (a frame they do not fit is unread). docs/perception.md reports what this
prints.
"""

from __future__ import annotations

import argparse
import collections
import time

import numpy as np


def measure(
    robot: str,
    frames: int,
    occluded: int,
    seed: int,
    verbose: bool = False,
    appearance: int = 500,
    detector: str = "color",
    checkpoint: str | None = None,
    min_confidence: float = 0.9,
    board: str = "model",
    camera_pose: int = 500,
    distractors: int = 0,
    distractor_frames: int = 500,
    arm_in_view: int = 0,
) -> dict:
    from src.envs.arm import primitives as P
    from src.envs.arm.env import build_scene
    from src.envs.arm.frames import random_layout
    from src.envs.arm.motion import Abort, Driver
    from src.envs.arm.observer import CameraObserver
    from src.envs.arm.perception import FrameRandomizer, Randomization

    scene = build_scene(
        robot, 10, 0.04, offscreen=True, fiducials=board == "markers", distractors=distractors, seed=seed
    )
    scene.reset()
    assert P.retract(scene).success
    # The camera observer's own reading of a frame: through the markers' pose (board=markers) or the model's.
    observer = CameraObserver(scene, detector, checkpoint=checkpoint, min_confidence=min_confidence, board=board)
    camera = observer.camera

    def look():
        """The scene as it is, read: (the detection, seconds rendering, seconds detecting). The renders are the
        frame and, for a detector that reads by colour, the robot's own pixels."""
        t0 = time.perf_counter()
        frame = camera.frame()
        robot = camera.robot_pixels() if observer.detector.uses_robot_pixels else None
        t1 = time.perf_counter()
        found = observer.read_frame(frame, ("A", "B"), robot)
        return found, t1 - t0, time.perf_counter() - t1

    randomizer = FrameRandomizer(scene)
    # The same, the camera left where it was calibrated: what lights and colours alone do.
    recolour = FrameRandomizer(scene, Randomization(camera_shift=0.0, camera_turn_deg=0.0))
    # The camera's pose alone: nothing else randomised.
    still = dict(light_scale=0.0, light_shift=0.0, cube_hue=0.0, cube_saturation=0.0, cube_value=0.0, board_scale=0.0)
    knock = FrameRandomizer(scene, Randomization(**still))
    rng = np.random.default_rng(seed)
    out = {}

    def tally(name, count, prepare):
        if count <= 0:
            return
        right = unread = wrong = 0
        why = collections.Counter()  # what the unread frames said
        render_s = detect_s = 0.0
        for _ in range(count):
            start, a, b = random_layout(rng, scene.grid_size)
            scene.mark_key_cells(start)
            scene.move_cube("A", a)
            scene.move_cube("B", b)
            prepare(a)
            found, rendering, detecting = look()
            render_s, detect_s = render_s + rendering, detect_s + detecting
            # Where the cubes rest now: the arm's moves in `hand_over` can push one.
            truth = {k: scene.world_to_cell(scene.cube_pose(k).pos) for k in ("A", "B")}
            if found.readable:
                right += found.cells == truth
                wrong += found.cells != truth
                if found.cells != truth and verbose:
                    print(f"  {name}: {truth} read as {found.cells}", flush=True)
            else:  # a cube it did name must be right
                unread += 1
                why[found.why()] += 1
                named_wrong = any(c is not None and c != truth[k] for k, c in found.cells.items())
                wrong += named_wrong
                if named_wrong and verbose:
                    print(f"  {name}: {truth} read as {found.cells}, {found.why()}", flush=True)
        out[name] = _summary(count, right, unread, wrong, render_s, detect_s, why)
        print(name, out[name], flush=True)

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
    if arm_in_view > 0:
        out["arm_in_view"] = _arm_in_view(scene, look, camera, rng, arm_in_view)
        print("arm_in_view", out["arm_in_view"], flush=True)
    scene.close()
    return out


def _arm_in_view(scene, look, camera, rng, count: int) -> dict:
    """Frames with the arm standing over the board in one of the poses the learned detector's frames use
    (`src.envs.arm.frames`), its joints jittered. The truth is the simulator's: a cube is hidden when less than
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

    labels = ("A", "B")
    joints = list(scene.robots[0].robot_joints)
    away = joint_positions(scene, joints)
    poses = arm_poses_over_board(scene, joints)
    right = unread = wrong = hidden_cubes = 0
    why = collections.Counter()  # what the unread frames said
    render_s = detect_s = 0.0
    for _ in range(count):
        set_joint_positions(scene, joints, away)
        start, a, b = random_layout(rng, scene.grid_size)
        scene.mark_key_cells(start)
        scene.move_cubes({"A": (a, (0.0, 0.0), 0.0), "B": (b, (0.0, 0.0), 0.0)})
        alone = camera.cube_pixels(labels)
        pose = poses[int(rng.integers(len(poses)))]
        set_joint_positions(scene, joints, pose + rng.uniform(-JOINT_JITTER, JOINT_JITTER, len(joints)))
        seen = camera.cube_pixels(labels)
        hidden = {k: is_hidden(alone[k], seen[k]) for k in labels}
        hidden_cubes += sum(hidden.values())
        found, rendering, detecting = look()
        render_s, detect_s = render_s + rendering, detect_s + detecting
        truth = {k: scene.world_to_cell(scene.cube_pose(k).pos) for k in labels}
        given = {k: found.cells.get(k) for k in labels}
        if any(given[k] is not None and given[k] != truth[k] for k in labels):
            wrong += 1
        elif all(hidden[k] for k in labels if given[k] is None):  # every cube not read is truly hidden
            right += 1
        else:
            unread += 1
            why[found.why()] += 1
    set_joint_positions(scene, joints, away)
    return _summary(count, right, unread, wrong, render_s, detect_s, why, hidden_cubes=hidden_cubes)


def _summary(count, right, unread, wrong, render_s, detect_s, why, **extra) -> dict:
    """One condition's counts, its mean render and detection milliseconds, and what its unread frames said."""
    return dict(
        frames=count,
        right=right,
        unread=unread,
        wrong=wrong,
        **extra,
        render_ms=1e3 * render_s / count,
        detect_ms=1e3 * detect_s / count,
        unread_why=dict(why.most_common(6)),
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="Panda")
    p.add_argument("--frames", type=int, default=2000)
    p.add_argument("--occluded", type=int, default=200)
    p.add_argument("--appearance", type=int, default=500, help="frames randomised in all but the camera's pose")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--verbose", action="store_true", help="print each wrong frame")
    p.add_argument("--detector", default="color", choices=["color", "learned"])
    p.add_argument("--checkpoint", help="the learned detector's: a train_perception.py best.ckpt or runs:/<id>")
    p.add_argument("--min-confidence", type=float, default=0.9, help="the learned detector's")
    p.add_argument("--board", default="model", choices=["model", "markers"], help="where the camera's pose comes from")
    p.add_argument("--camera-pose", type=int, default=500, help="frames with only the camera's pose randomised")
    p.add_argument("--distractors", type=int, default=0, help="boxes in the cubes' colours off the board (0: none)")
    p.add_argument("--distractor-frames", type=int, default=500, help="frames with the distractors moved about")
    p.add_argument("--arm-in-view", type=int, default=200, help="frames with the arm over the board in a stored pose")
    args = p.parse_args(argv)
    measure(
        args.robot,
        args.frames,
        args.occluded,
        args.seed,
        args.verbose,
        args.appearance,
        args.detector,
        args.checkpoint,
        args.min_confidence,
        args.board,
        args.camera_pose,
        args.distractors,
        args.distractor_frames,
        args.arm_in_view,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
