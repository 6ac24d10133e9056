"""The camera observer: the perception camera's frames read into cells by the colour detector, an occluded cube
reported rather than guessed, and a camera-observed arm episode (rendered offscreen: MUJOCO_GL, egl by default)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("robosuite")

from src.envs.arm import primitives as P  # noqa: E402
from src.envs.arm.env import ArmEnv, build_scene  # noqa: E402
from src.envs.arm.motion import Driver  # noqa: E402
from src.envs.arm.perception import AMBIGUOUS, OCCLUDED, UNSEEN, BoardCamera, ColorDetector  # noqa: E402
from src.envs.base import EnvConfigError  # noqa: E402
from src.task.decision import Decision  # noqa: E402
from src.task.world import FailureModel  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def board():
    """A Panda scene with the perception camera, its arm retracted out of view, and the colour detector."""
    scene = build_scene("Panda", 10, 0.04, offscreen=True)
    scene.reset()
    scene.reset_to((2, 3), (7, 6), (0, 9))
    assert P.retract(scene).success
    camera = BoardCamera(scene)
    yield scene, camera, ColorDetector(scene, camera.calibration)
    scene.close()


@pytest.mark.renders
def test_the_color_detector_maps_rendered_frames_of_known_layouts_to_their_cells(board):
    """Random layouts (the start markers left where the episode began, so a marker and a cube of one colour are
    often both in view): every cube's cell as the layout has it, every corner included."""
    scene, camera, detect = board
    rng = np.random.default_rng(0)
    layouts = [((0, 0), (9, 9)), ((9, 0), (0, 9))]
    layouts += [tuple((int(c) // 10, int(c) % 10) for c in rng.choice(100, 2, replace=False)) for _ in range(18)]
    for a, b in layouts:
        scene.move_cubes({"A": (a, (0.0, 0.0), 0.0), "B": (b, (0.0, 0.0), 0.0)})
        found = detect(camera.frame())
        assert found.readable, (a, b, found.why())
        assert found.cells == {"A": a, "B": b}


@pytest.mark.renders
def test_an_occluded_cube_is_reported_not_guessed(board):
    """The gripper's hand between the camera and cube A, as after a pick or place beside it: the detector gives A no
    cell and says why, while B, in view, is still read; with the arm retracted A is read again."""
    scene, camera, detect = board
    scene.move_cube("A", (5, 4))
    scene.move_cube("B", (2, 7))
    scene.sim.forward()
    # The hand's palm (about 6 cm above the grip site, between the open fingers) on the camera's line of sight to
    # A's centre, 10 cm above the table: the fingertips hang a few centimetres above the cube's far side.
    cube, eye = scene.cube_pose("A").pos, camera.calibration.pos
    palm = cube + (eye - cube) * (scene.table_top_z + 0.10 - cube[2]) / (eye[2] - cube[2])
    drv = Driver(scene, 600)
    drv.move(palm - [0, 0, 0.06], drv.sp_rot, tol="approach", name="hide")
    found = detect(camera.frame())
    assert found.problems.get("A") in (OCCLUDED, UNSEEN, AMBIGUOUS) and found.cells.get("A") is None, found
    assert found.cells["B"] == (2, 7) and not found.readable
    assert P.retract(scene).success
    assert detect(camera.frame()).cells == {"A": (5, 4), "B": (2, 7)}


@pytest.mark.renders
def test_the_robots_own_coloured_parts_are_never_read_as_a_cube(board):
    """The arm painted in cube A's red and standing over the board, A in full view elsewhere: leaving out the robot's
    own pixels (its model drawn at its joints), the detector reads A on its cell; reading the frame whole, it does
    not (the painted arm passes A's band and size)."""
    from src.envs.arm.frames import arm_poses_over_board, joint_positions, set_joint_positions
    from src.envs.arm.scene import CUBE_RGBA

    scene, camera, detect = board
    model, joints = scene.sim.model, list(scene.robots[0].robot_joints)
    away, saved = joint_positions(scene, joints), model.geom_rgba[camera.robot_geoms].copy()
    over = arm_poses_over_board(scene, joints, count=1)[0]
    try:
        model.geom_rgba[camera.robot_geoms] = CUBE_RGBA["A"]
        for a in ((1, 1), (1, 8), (8, 1), (8, 8)):  # one of the board's corners is clear of the pose's arm
            set_joint_positions(scene, joints, away)
            scene.move_cubes({"A": (a, (0.0, 0.0), 0.0), "B": ((5, 5), (0.0, 0.0), 0.0)})
            alone = camera.cube_pixels(["A"])["A"]
            set_joint_positions(scene, joints, over)
            if camera.cube_pixels(["A"])["A"] == alone:  # nothing of A hidden
                break
        else:
            pytest.fail("the arm's pose hides a part of A at every corner")
        frame, robot = camera.frame(), camera.robot_pixels()
        assert robot.sum() > 4 * detect.face_area  # the painted arm is in view, bigger than a cube
        assert detect(frame, labels=["A"], robot=robot).cells == {"A": a}
        whole = detect(frame, labels=["A"])
        assert whole.cells.get("A") != a, whole.cells
    finally:
        model.geom_rgba[camera.robot_geoms] = saved
        set_joint_positions(scene, joints, away)
    assert detect(camera.frame()).cells["A"] == a


@pytest.mark.renders
def test_a_pale_cube_is_read_whole_from_its_pixels_at_the_colours_floor(board):
    """Cube A painted paler, as the randomiser and a dim light make it: with no pixel grown from the band's floor it
    is not read at all; grown from the pixels at the floor (hysteresis), it is read on its cell. Paler still, a blob
    in the grown band with no pixel at the floor (as a key-cell marker under a bright light) is never a candidate."""
    scene, camera, detect = board
    geoms = camera.cube_geoms["A"]
    saved = scene.sim.model.geom_rgba[geoms].copy()
    a = (2, 3)  # where the paint was measured to pass the floor nowhere (0.33) under the scene's lights
    scene.move_cubes({"A": (a, (0.0, 0.0), 0.0), "B": ((7, 6), (0.0, 0.0), 0.0)})
    try:
        for green_blue, floor_only, grown in ((0.33, None, a), (0.4, None, None)):
            scene.sim.model.geom_rgba[geoms, :3] = [0.85, green_blue, green_blue]
            scene.sim.forward()
            frame = camera.frame()
            assert ColorDetector(scene, camera.calibration, grow=0)(frame).cells.get("A") == floor_only
            assert detect(frame).cells.get("A") == grown, green_blue
    finally:
        scene.sim.model.geom_rgba[geoms] = saved
        scene.sim.forward()


@pytest.mark.renders
def test_the_color_detector_reads_five_cubes_beside_start_markers_in_their_colours():
    """Five cubes (a permute task's A to E: red, green, blue, yellow, magenta) on random layouts whose start-cell
    markers are drawn in the cubes' colours, a cube on its own marker half the time: every cube is read on its cell.
    (Markers in the cubes' full colours passed for a second yellow or magenta cube in 4 of 12 such frames.)"""
    from src.envs.arm.frames import layout_task, random_layout

    scene = build_scene("Panda", 10, 0.04, offscreen=True, task=layout_task(5))
    try:
        scene.reset()
        assert P.retract(scene).success
        camera = BoardCamera(scene)
        detect = ColorDetector(scene, camera.calibration)
        labels = scene.cube_labels
        assert labels == ("A", "B", "C", "D", "E")
        rng = np.random.default_rng(1)
        for _ in range(16):
            start, cells = random_layout(rng, scene.grid_size, len(labels))
            scene.mark_key_cells(start)
            scene.move_cubes({k: (cell, (0.0, 0.0), 0.0) for k, cell in zip(labels, cells, strict=True)})
            found = detect(camera.frame(), labels, camera.robot_pixels())
            assert found.readable, (cells, found.why())
            assert found.cells == dict(zip(labels, cells, strict=True))
    finally:
        scene.close()


def test_a_camera_observed_episode_retracts_to_read_the_board_and_swaps(tmp_path):
    """env.observer=camera: the expert's swap on the Panda with an injected slip. Every observation the planner
    gets is read from a frame and equals the state's; the arm, over the board after each primitive, retracts to
    look again, and the records say so."""
    from src.evaluation.rollout import rollout_episode
    from src.evaluation.run import build_baseline

    env = ArmEnv(robot="Panda", observer="camera", failures=FailureModel(0.0, 0.0, 0.0))
    try:
        obs = env.reset(seed=[0, 1])
        assert (obs["cube_a"], obs["cube_b"]) == (env.state.a, env.state.b)
        env.failures = FailureModel(1.0, 0.0, 0.0)
        obs, info = env.step(Decision("PickA"))  # slips: the gripper is empty again, A back on its cell
        assert info.event.label == "pick_slip" and obs["gripper_full"] is False
        records = info.extras["perception"]
        assert len(records) == 2 and not any(r["error"] for r in records)  # reset's observation, then this one
        env.failures = FailureModel(0.0, 0.0, 0.0)
        episode = rollout_episode(build_baseline("expert", 10), env, seed=[0, 1], max_steps=20)
    finally:
        env.close()
    assert episode["success"], episode
    assert episode["perception_errors"] == 0
    assert len(episode["perception"]) == episode["steps"]  # reset's and each step's but End's
    assert episode["reobservations"] == sum(r["looks"] - 1 for r in episode["perception"]) > 0


def test_a_bad_observer_or_look_count_is_refused():
    with pytest.raises(EnvConfigError, match=r"env\.observer='eyes' is not allowed; one of: state, camera"):
        ArmEnv(observer="eyes")
    with pytest.raises(EnvConfigError, match=r"env\.perception\.looks=0 is not allowed"):
        ArmEnv(observer="camera", perception={"looks": 0})


def test_a_bad_perception_setting_is_one_line_and_exit_2(tiny_checkpoint, tmp_path):
    """Through evaluate.py: an unknown detector, a frame size out of range and the learned detector without its
    checkpoint, each one error line, exit 2, no MLflow run, before the scene's and the planner's libraries load."""
    import subprocess
    import sys

    from tests.helpers import REPO

    for bad, named in (
        (["env.perception.detector=sonar"], "env.perception.detector='sonar' is not allowed; one of: color, learned"),
        (["env.perception.width=8"], "env.perception.width=8 is not allowed; give pixels from 32 to 4096"),
        (["env.perception.board=tags"], "env.perception.board='tags' is not allowed; one of: model, markers"),
        (
            ["env/perception=learned"],
            "env.perception.checkpoint is not set; give the best.ckpt (or runs:/<id>) of a train_perception.py run",
        ),
    ):
        proc = subprocess.run(
            [sys.executable, "evaluate.py", f"checkpoint={tiny_checkpoint}", "env=robosuite", "env.observer=camera",
             *bad, f"hydra.run.dir={tmp_path / 'out'}", f"paths.mlruns_dir={tmp_path / 'mlruns'}"],
            cwd=REPO, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        lines = [x for x in proc.stderr.splitlines() if x.strip()]
        # The one line alone: refused before robosuite (whose import logs its robots) or torch loads.
        assert proc.returncode == 2 and lines == [f"error: {named}"], proc.stderr[-2000:]
        assert not (tmp_path / "mlruns").exists()
