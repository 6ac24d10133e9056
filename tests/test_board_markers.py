"""The board's ArUco markers: the camera's pose fitted from them in every frame, so that a knocked camera reads the
same cells, and a frame whose markers cannot be fitted is unreadable, never a guess (env.perception.board=markers)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("robosuite")

from src.envs.arm import primitives as P  # noqa: E402
from src.envs.arm.env import ArmEnv, build_scene  # noqa: E402
from src.envs.arm.observer import CameraObserver  # noqa: E402
from src.envs.arm.perception import (  # noqa: E402
    BoardCamera,
    Calibration,
    ColorDetector,
    FrameRandomizer,
    MarkerFit,
    Randomization,
    board_view,
)
from src.envs.arm.scene import FIDUCIALS, PERCEPTION_CAMERA  # noqa: E402
from src.envs.base import EnvConfigError  # noqa: E402
from src.task.world import FailureModel  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.renders]


@pytest.fixture(scope="module")
def marked():
    """A Panda scene with the board's markers, its arm retracted out of view. The tests that read it come first in
    this file: robosuite makes a scene's GL context current only when it builds it, so a scene built after this one
    would draw its frames."""
    scene = build_scene("Panda", 10, 0.04, offscreen=True, fiducials=True)
    scene.reset()
    scene.reset_to((2, 3), (7, 6), (0, 9))
    assert P.retract(scene).success
    yield scene, BoardCamera(scene)
    scene.close()


def _board_gap_px(scene, fitted: Calibration, truth: Calibration) -> float:
    """How far apart (pixels, at most over the cells) two calibrations put the centres of the cubes' top faces."""
    tops = np.array([scene.cell_to_world((x, y)) + [0, 0, scene.cube_half_size] for x in range(10) for y in range(10)])
    return float(np.linalg.norm(fitted.project(tops) - truth.project(tops), axis=1).max())


def test_the_markers_fit_the_camera_where_it_is_after_a_knock(marked):
    """With the camera where the model puts it, the fit finds all four markers and that pose; knocked by the
    randomiser (lights, colours and a few mm and degrees of pose), the fit follows the camera to where it now is (it
    maps the board as the moved camera does, within a quarter of a cell; the model's calibration is further off), and the colour
    detector reading through it gives the layout's cells."""
    scene, camera = marked
    fit = MarkerFit(scene, camera.calibration)
    nominal = fit(camera.frame())
    assert fit.last_markers == list(FIDUCIALS) and fit.last_error_px < 1.0
    assert _board_gap_px(scene, nominal, camera.calibration) < 1.0

    detect = ColorDetector(scene, camera.calibration)
    randomizer = FrameRandomizer(scene)
    rng = np.random.default_rng(3)
    model_gaps, fitted_frames = [], 0
    try:
        for _ in range(10):
            randomizer.apply(rng)
            truth = Calibration.of_camera(scene.sim, PERCEPTION_CAMERA, camera.width, camera.height)
            a, b = (tuple(int(v) for v in divmod(int(c), 10)) for c in rng.choice(100, 2, replace=False))
            scene.move_cubes({"A": (a, (0.0, 0.0), 0.0), "B": (b, (0.0, 0.0), 0.0)})
            frame = camera.frame()
            fitted = fit(frame)
            if fitted is None:  # a marker out of view (the knock, or a dim light): the moved pose cannot be checked
                assert len(fit.last_markers) < len(FIDUCIALS), (fit.last_markers, fit.last_error_px)
                continue
            fitted_frames += 1
            assert _board_gap_px(scene, fitted, truth) < 3.75  # a quarter of a cell (15 px)
            model_gaps.append(_board_gap_px(scene, camera.calibration, truth))
            detect.calibrate(fitted)
            found = detect(frame)
            assert found.readable and found.cells == {"A": a, "B": b}, (a, b, found.why(), found.cells)
    finally:
        randomizer.restore()
    # Found in the frame upsampled (`MARKER_UPSAMPLE`), the markers fit all ten of these knocks (6 as first built).
    assert fitted_frames >= 9 and max(model_gaps) > 5.0  # the model's calibration no longer fits the knocked camera


def _module_geoms(scene, marker: int) -> list[int]:
    """The geoms of ``marker``'s black modules."""
    model = scene.sim.model
    return [i for i in range(model.ngeom) if (model.geom_id2name(i) or "").startswith(f"fiducial{marker}_")]


def test_a_knocked_camera_with_two_markers_out_of_view_is_read_through_its_turn_fitted_to_the_others(marked):
    """A knock of a few mm and up to 2 degrees takes the near markers past the frame's edge in some frames (or a
    light loses a pair): the two markers left fit the camera's turn about where it stands, which maps the board
    within 2 px of the knocked camera (a cell is about 14), where the model's calibration is 5 px off or more; the
    colour detector reads the layout through it. One marker alone fits nothing."""
    scene, camera = marked
    model = scene.sim.model
    knock = FrameRandomizer(
        scene,
        Randomization(light_scale=0.0, light_shift=0.0, cube_hue=0.0, cube_saturation=0.0, cube_value=0.0,
                      board_scale=0.0, camera_turn_deg=2.0),
    )  # fmt: skip
    detect = ColorDetector(scene, camera.calibration)
    rng = np.random.default_rng(4)
    hidden_pairs, knocked = ((2, 3), (0, 1)), 0
    try:
        for k in range(16):
            knock.apply(rng)
            truth = Calibration.of_camera(scene.sim, PERCEPTION_CAMERA, camera.width, camera.height)
            if _board_gap_px(scene, camera.calibration, truth) < 5.0:
                continue  # a knock the model's calibration still reads
            knocked += 1
            a, b = (tuple(int(v) for v in divmod(int(c), 10)) for c in rng.choice(100, 2, replace=False))
            scene.move_cubes({"A": (a, (0.0, 0.0), 0.0), "B": (b, (0.0, 0.0), 0.0)})
            hidden = hidden_pairs[k % 2]
            for hide in (hidden, (*hidden, hidden_pairs[(k + 1) % 2][0])):
                geoms = [g for m in hide for g in _module_geoms(scene, m)]
                model.geom_rgba[geoms] = [1.0, 1.0, 1.0, 1.0]
                scene.sim.forward()
                fit = MarkerFit(scene, camera.calibration)
                fitted = fit(camera.frame())
                model.geom_rgba[geoms] = [0.0, 0.0, 0.0, 1.0]
                scene.sim.forward()
                assert fit.last_markers == sorted(set(FIDUCIALS) - set(hide))
                if len(hide) == 3:
                    assert fitted is None, fit.last_error_px
                    continue
                assert fitted is not None, (fit.last_markers, fit.last_error_px)
                assert _board_gap_px(scene, fitted, truth) < 2.0
                detect.calibrate(fitted)
                found = detect(camera.frame())
                assert found.readable and found.cells == {"A": a, "B": b}, (a, b, found.why(), found.cells)
    finally:
        knock.restore()
        detect.calibrate(camera.calibration)
    assert knocked >= 4


def test_a_frame_without_its_markers_is_unreadable_board(marked):
    """Markers hidden (drawn in the table's white): no pose, and the observer reads no cube from the frame."""
    scene, camera = marked
    model = scene.sim.model
    dark = [g for m in FIDUCIALS for g in _module_geoms(scene, m)]
    saved = model.geom_rgba[dark].copy()
    try:
        model.geom_rgba[dark] = [1.0, 1.0, 1.0, 1.0]
        scene.sim.forward()
        observer = CameraObserver(scene, board="markers")
        observer.reset()
        found = observer.read_frame(observer.camera.frame(), ["A", "B"])
        assert not found.readable and found.why() == "unreadable:board" and found.cells == {}
    finally:
        model.geom_rgba[dark] = saved
        scene.sim.forward()
    truth = {k: scene.world_to_cell(scene.cube_pose(k).pos) for k in ("A", "B")}
    assert observer.read_frame(observer.camera.frame(), ["A", "B"]).cells == truth


def test_a_knocked_camera_seen_through_the_markers_gives_the_board_view_it_gave_before(marked):
    """The board seen from above (what the learned detector reads), warped through the markers' fit of a knocked
    camera's frame, is the view the camera gave where the model puts it, to a few grey levels on average; warped
    through the model's calibration, the board is shifted (the checkerboard's squares misaligned) in most frames."""
    scene, camera = marked
    fit = MarkerFit(scene, camera.calibration)
    still = board_view(camera.frame(), camera.calibration, scene, 8, 1).astype(float)
    pose_only = dict(light_scale=0, light_shift=0, cube_hue=0, cube_saturation=0, cube_value=0, board_scale=0)
    knock = FrameRandomizer(scene, Randomization(**pose_only))
    rng = np.random.default_rng(5)

    def gap(view):  # mean absolute difference over the board, the margin left out
        return float(np.abs(view.astype(float) - still)[8:-8, 8:-8].mean())

    fitted, shifted = 0, 0
    try:
        for _ in range(8):
            knock.apply(rng)
            frame = camera.frame()
            pose = fit(frame)
            if pose is None:  # unreadable: no view is read from it
                continue
            fitted += 1
            through_fit, through_model = (
                gap(board_view(frame, pose, scene, 8, 1)),
                gap(board_view(frame, camera.calibration, scene, 8, 1)),
            )
            assert through_fit < 6.0 and through_fit <= through_model + 0.01, (through_fit, through_model)
            shifted += through_model > 3 * through_fit
    finally:
        knock.restore()
    assert fitted >= 6 and shifted >= fitted // 2, (fitted, shifted)


def test_a_camera_episode_through_the_markers_swaps():
    """env.perception.board=markers in the arm's loop: the expert's swap with a slip, every observation read
    through the pose fitted from that frame."""
    from src.evaluation.rollout import rollout_episode
    from src.evaluation.run import build_baseline

    env = ArmEnv(
        robot="Panda", observer="camera", perception={"board": "markers"}, failures=FailureModel(0.5, 0.0, 0.0)
    )
    try:
        obs = env.reset(seed=[0, 1])
        assert (obs["cube_a"], obs["cube_b"]) == (env.state.a, env.state.b)
        episode = rollout_episode(build_baseline("expert", 10), env, seed=[0, 1], max_steps=30)
    finally:
        env.close()
    assert episode["success"] and episode["perception_errors"] == 0, episode


def test_an_unknown_board_and_a_scene_without_markers_are_refused():
    with pytest.raises(EnvConfigError, match=r"env\.perception\.board='tags' is not allowed; one of: model, markers"):
        ArmEnv(observer="camera", perception={"board": "tags"})
    with pytest.raises(ValueError, match="no fiducials"):
        scene = build_scene("Panda", 10, 0.04, offscreen=True)
        try:
            MarkerFit(scene, BoardCamera(scene).calibration)
        finally:
            scene.close()


def test_distractors_in_the_cubes_colours_are_not_read_as_cubes():
    """Six distractors (cube-sized boxes in the cubes' colours) moved about the table beside the board: the colour
    detector, through the markers' pose, reads the two cubes' cells in every frame."""
    scene = build_scene("Panda", 10, 0.04, offscreen=True, fiducials=True, distractors=6)
    try:
        scene.reset()
        assert P.retract(scene).success
        camera = BoardCamera(scene)
        observer = CameraObserver(scene, board="markers")
        rng = np.random.default_rng(5)
        for _ in range(10):
            scene.place_distractors(rng)
            a, b = (tuple(int(v) for v in divmod(int(c), 10)) for c in rng.choice(100, 2, replace=False))
            scene.move_cubes({"A": (a, (0.0, 0.0), 0.0), "B": (b, (0.0, 0.0), 0.0)})
            found = observer.read_frame(camera.frame(), ["A", "B"])
            assert found.readable and found.cells == {"A": a, "B": b}, (a, b, found.why(), found.cells)
    finally:
        scene.close()
    with pytest.raises(EnvConfigError, match=r"env\.perception\.distractors=13 is not allowed; give 0 to 12"):
        ArmEnv(observer="camera", perception={"distractors": 13})


def test_a_randomised_view_draws_each_episodes_own_scene_and_leaves_the_episode_as_it_was():
    """env/view=cluttered (randomise, six distractors, the robot's parts painted): a seed's reset draws the same
    lights, camera pose, distractor places and painted parts every time, another seed others; the episode's start
    cells are the nominal view's, and the camera reads them through the markers. A randomise that is not a boolean,
    and a robot_paint out of [0, 1] or without randomise, are one line."""

    def drawn(env):
        m = env.scene.sim.model
        distractor = m.geom_pos[m.geom_name2id("distractor0")]
        return np.concatenate(
            [m.light_diffuse.ravel(), m.cam_pos.ravel(), distractor, m.geom_matid, m.geom_rgba.ravel()]
        )

    cluttered = {"board": "markers", "randomise": True, "distractors": 6, "robot_paint": 0.3}
    env = ArmEnv(robot="Panda", observer="camera", perception=cluttered)
    try:
        first = env.reset(seed=[0, 1])
        one = drawn(env)
        m, parts = env.scene.sim.model, env.randomizer.robot_parts
        nominal = env.randomizer.nominal
        painted = parts[
            (m.geom_matid[parts] != nominal["geom_matid"][parts])
            | (m.geom_rgba[parts] != nominal["geom_rgba"][parts]).any(1)
        ]
        cube_colours = {tuple(nominal["geom_rgba"][g][:3]) for g in env.randomizer.cubes}
        assert 0 < len(painted) < len(parts) and env.robot_paint == 0.3
        assert {tuple(m.geom_rgba[g][:3]) for g in painted} <= cube_colours
        assert (first["cube_a"], first["cube_b"]) == (env.state.a, env.state.b)
        env.reset(seed=[0, 2])
        assert not np.allclose(drawn(env), one)
        again = env.reset(seed=[0, 1])
        np.testing.assert_array_equal(drawn(env), one)
        assert again == first
    finally:
        env.close()
    env = ArmEnv(robot="Panda", observer="camera", perception={"board": "markers"})
    try:
        nominal = env.reset(seed=[0, 1])
    finally:
        env.close()
    assert (nominal["cube_a"], nominal["cube_b"], nominal["temp"]) == (first["cube_a"], first["cube_b"], first["temp"])
    with pytest.raises(EnvConfigError, match=r"env\.perception\.randomise='yes' is not allowed; true or false"):
        ArmEnv(observer="camera", perception={"randomise": "yes"})
    with pytest.raises(EnvConfigError, match=r"env\.perception\.robot_paint=1\.5 is not allowed; give the share"):
        ArmEnv(observer="camera", perception={"randomise": True, "robot_paint": 1.5})
    with pytest.raises(EnvConfigError, match=r"env\.perception\.robot_paint=0\.3 needs env\.perception\.randomise"):
        ArmEnv(observer="camera", perception={"robot_paint": 0.3})


def test_the_robots_parts_painted_in_the_cubes_colours_are_not_read_as_cubes():
    """The arm standing over the board, every visual part of it painted in a cube's colour: the colour detector,
    which leaves the robot's own pixels out, reads each frame as it reads the robot as built, and gives no cube a
    cell not its own; `restore` puts the robot's own colours back."""
    from src.envs.arm.frames import arm_poses_over_board, set_joint_positions

    scene = build_scene("Panda", 10, 0.04, offscreen=True, fiducials=True)
    try:
        scene.reset()
        camera = BoardCamera(scene)
        observer = CameraObserver(scene, board="markers")
        painter = FrameRandomizer(scene, Randomization(robot_paint=1.0))
        joints = list(scene.robots[0].robot_joints)
        poses = arm_poses_over_board(scene, joints, count=6)
        nominal = scene.sim.model.geom_rgba.copy()
        rng = np.random.default_rng(3)
        read = 0
        for pose in poses:
            a, b = (tuple(int(v) for v in divmod(int(c), 10)) for c in rng.choice(100, 2, replace=False))
            scene.move_cubes({"A": (a, (0.0, 0.0), 0.0), "B": (b, (0.0, 0.0), 0.0)})
            set_joint_positions(scene, joints, pose)
            painter.restore()
            as_built = observer.read_frame(camera.frame(), ["A", "B"])
            painter.paint_robot(rng)
            scene.sim.forward()
            painted = observer.read_frame(camera.frame(), ["A", "B"])
            assert (painted.cells, painted.problems) == (as_built.cells, as_built.problems), (a, b)
            assert {k: v for k, v in painted.cells.items() if v != {"A": a, "B": b}[k]} == {}
            read += len(painted.cells)
        assert read > 0
        painter.restore()
        np.testing.assert_array_equal(scene.sim.model.geom_rgba, nominal)
    finally:
        scene.close()
