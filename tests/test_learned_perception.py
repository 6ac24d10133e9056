"""The learned detector's pieces: the seeded frame generator, train_perception.py end to end on a tiny config (its
MLflow run, curves, datasets and logged model), the detector built from that checkpoint, and bad input refused."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("robosuite")

from src.envs.arm.frames import FrameSpec, hidden_label, render_frames  # noqa: E402
from tests.helpers import REPO, compose_train, one_line_error  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.mark.renders
def test_frame_generator_is_seeded_and_labels_each_cube_cell_or_hidden():
    """Chunks of Panda and Baxter frames: the same seed gives the same frames and labels in one process or with a
    pool of two for the robot with two chunks (Panda; Baxter's one chunk is rendered in the calling process, as
    `render_frames` does); another seed other frames. A frame is stored as the board seen from above, and with the
    arm away each cube's label is the cell where its colour is in that view, for two cubes or three. With the arm
    over the board some cube is labelled hidden, and a lifted cube always is."""
    specs = [FrameSpec(robot=r, arm_p=0.0, lifted_p=0.0, randomized_p=0.0) for r in ("Panda", "Baxter")]
    # Three chunks: Panda's two go to a pool of two, so the pool is exercised once, without a second one for Baxter.
    one = render_frames(specs, 30, [3, 1], workers=1, chunk=10)
    two = render_frames(specs, 30, [3, 1], workers=2, chunk=10)
    for key in ("images", "labels", "randomized", "arm", "robot"):
        np.testing.assert_array_equal(one[key], two[key])
    other = render_frames(specs[:1], 10, [3, 2], workers=1, chunk=10)
    assert not np.array_equal(one["labels"][:10], other["labels"])
    assert one["images"].shape == (30, 96, 96, 3) and one["images"].dtype == np.uint8
    assert list(one["robot"][::10]) == ["Panda", "Baxter", "Panda"]
    assert (one["labels"][:, 0] != one["labels"][:, 1]).all()  # two distinct cells

    hidden = hidden_label(10)
    over = render_frames([FrameSpec(arm_p=1.0, lifted_p=0.5, randomized_p=0.5)], 20, [3, 3], workers=1, chunk=10)
    # The arm's poses too: reached by its controller in each process, from the same seeded start.
    pooled = render_frames([FrameSpec(arm_p=1.0, lifted_p=0.5, randomized_p=0.5)], 20, [3, 3], workers=2, chunk=10)
    for key in ("images", "labels", "arm"):
        np.testing.assert_array_equal(over[key], pooled[key])
    assert over["arm"].all() and 5 < over["randomized"].sum() < 25
    assert (over["labels"] == hidden).any() and (over["labels"] < hidden).any()
    assert (over["labels"] == hidden).all(axis=1).sum() < len(over["labels"])
    lifted = np.flatnonzero(over["lifted"] >= 0)
    assert 5 < len(lifted) < 25 and (over["labels"][lifted, over["lifted"][lifted]] == hidden).all()

    three = render_frames([FrameSpec(cubes=3, arm_p=0.0, lifted_p=0.0, randomized_p=0.0)], 10, [3, 4], chunk=10)
    assert three["labels"].shape == (10, 3) and all(len(set(row)) == 3 for row in three["labels"].tolist())
    for frames in (one, three):
        for image, label in zip(frames["images"], frames["labels"], strict=True):
            assert [_colour_at(image, int(cell)) for cell in label] == ["red", "green", "blue"][: len(label)]


def _colour_at(view: np.ndarray, cell: int, cell_px: int = 8, margin: int = 1) -> str:
    """The cube colour (red, green, blue; or none) at the centre of ``cell``'s block of a board view: the middle
    four pixels, where the top of a cube resting there is, however it is turned."""
    x, y = divmod(cell, 10)
    r0, c0 = (x + margin) * cell_px + cell_px // 2, (y + margin) * cell_px + cell_px // 2
    r, g, b = view[r0 - 1 : r0 + 1, c0 - 1 : c0 + 1].reshape(-1, 3).astype(float).mean(0)
    for name, (hi, lo1, lo2) in {"red": (r, g, b), "green": (g, r, b), "blue": (b, r, g)}.items():
        if hi > 1.5 * max(lo1, lo2) and hi > 60:
            return name
    return "none"


def _tiny_command(tmp_path, *extra) -> list[str]:
    return [sys.executable, "train_perception.py", "debug=tiny_perception", f"hydra.run.dir={tmp_path / 'out'}",
            f"paths.cache_dir={tmp_path / 'cache'}", f"paths.mlruns_dir={tmp_path / 'mlruns'}", *extra]  # fmt: skip


def _tiny_run(tmp_path, *extra) -> dict:
    """What `_tiny_command` runs, in this process: the run's metrics."""
    from src.training.model_kinds import BOARD_ENCODER
    from src.training.run import run_training

    cfg = compose_train(["debug=tiny_perception", *extra], tmp_path, config_name="train_perception")
    return run_training(cfg, BOARD_ENCODER)


# The tests of the one tiny run go to one test worker, which makes it once (`make test`'s --dist loadgroup).
ON_THE_TINY_RUN = pytest.mark.xdist_group("tiny-encoder")


@pytest.fixture(scope="module")
def tiny_encoder(tmp_path_factory, seed_store):
    """A finished tiny train_perception.py run: (its directory, the MLflow client, the run)."""
    import mlflow

    tmp = tmp_path_factory.mktemp("tiny_encoder")
    seed_store(tmp / "mlruns")
    _tiny_run(tmp)
    client = mlflow.MlflowClient(f"sqlite:///{tmp / 'mlruns' / 'mlflow.db'}")
    (experiment,) = [e for e in client.search_experiments() if e.name == "swap-cubes-perception"]
    (run,) = client.search_runs([experiment.experiment_id])
    return tmp, client, run


@pytest.mark.renders
@ON_THE_TINY_RUN
def test_train_perception_runs_end_to_end_on_a_tiny_config(tiny_encoder):
    """One epoch on 64 rendered frames: a FINISHED run with its config, the val curve, each test split's scores,
    the five splits as dataset inputs (cached), the best checkpoint and the encoder as a logged PyTorch model that
    maps frames to each cube's classes (100 cells and hidden)."""
    import mlflow
    import torch

    tmp, client, run = tiny_encoder
    assert run.info.status == "FINISHED"
    assert run.data.params["model/min_confidence"] == "0.9"
    for split in ("val", "nominal", "randomised", "arm"):
        for key in ("frame_acc", "cube_acc", "wrong", "unread", "loss", "ece"):
            assert 0.0 <= run.data.metrics[f"{split}/{key}"] <= (np.inf if key == "loss" else 1.0)
    assert [m.step for m in client.get_metric_history(run.info.run_id, "val/frame_acc")] == [0]
    inputs = {d.dataset.name: d for d in run.inputs.dataset_inputs}
    assert sorted(inputs) == sorted(["train", "val", "nominal", "randomised", "arm"])
    assert all(run.data.tags[f"data.cache.{s}"] == "built" for s in inputs)
    assert len(list((tmp / "cache").glob("*.npz"))) == 5
    artifacts = [a.path for a in client.list_artifacts(run.info.run_id, "checkpoints")]
    assert artifacts == ["checkpoints/best.ckpt"]
    mlflow.set_tracking_uri(f"sqlite:///{tmp / 'mlruns' / 'mlflow.db'}")
    model = mlflow.pytorch.load_model(run.data.tags["encoder_model"])
    logits = model(torch.zeros((3, 96, 96, 3), dtype=torch.uint8))  # board views: 12 cells of 8 pixels a side
    assert tuple(logits.shape) == (3, 2, 101)
    # Its requirements are named, pinned to this environment, not inferred from whatever `src` imports.
    from importlib.metadata import version

    listed = Path(mlflow.pyfunc.get_model_dependencies(run.data.tags["encoder_model"])).read_text().split()
    names = {r.split("==")[0] for r in listed}
    assert names == {"mlflow", "torch", "cloudpickle", "lightning", "numpy"}, listed
    assert {f"lightning=={version('lightning')}", f"numpy=={version('numpy')}"} <= set(listed)


@pytest.mark.renders
@ON_THE_TINY_RUN
def test_the_learned_detector_reads_through_the_trained_checkpoint(tiny_encoder):
    """The camera observer's detector built from the run's best.ckpt: each cube it is asked for has a cell on the
    board or a reason, never both, and only the cubes asked for; what the robot's own pixels show is not read;
    a checkpoint of another model is one line."""
    import cv2

    from src.envs.arm import primitives as P
    from src.envs.arm.env import build_scene
    from src.envs.arm.observer import build_detector
    from src.envs.arm.perception import AMBIGUOUS, OCCLUDED, BoardCamera
    from src.envs.base import EnvConfigError

    tmp, _, _ = tiny_encoder
    best = tmp / "out" / "checkpoints" / "best.ckpt"
    scene = build_scene("Panda", 10, 0.04, offscreen=True)
    try:
        scene.reset()
        assert P.retract(scene).success
        camera = BoardCamera(scene)
        detect = build_detector("learned", scene, camera.calibration, str(best), 0.01)
        found = detect(camera.frame())
        for label in ("A", "B"):
            assert (label in found.cells) != (label in found.problems), found
            assert found.problems.get(label, OCCLUDED) in (OCCLUDED, AMBIGUOUS)
        assert set(detect(camera.frame(), labels=["B"]).cells) | set(detect(camera.frame(), labels=["B"]).problems) == {
            "B"
        }
        # The robot's own pixels over the cells it read are not read: painted any colour there, the frame reads the same.
        read = set(found.cells.values())
        assert read, found
        robot = np.zeros((camera.height, camera.width), np.uint8)
        top, h = scene.table_top_z + 2 * scene.cube_half_size, 0.5 * scene.cell_size
        for cell in read:
            centre = scene.cell_to_world(cell)[:2]
            corners = [[*(centre + [dx, dy]), top] for dx, dy in ((-h, -h), (-h, h), (h, h), (h, -h))]
            cv2.fillConvexPoly(robot, np.rint(camera.calibration.project(corners)).astype(np.int32), 1)
        frame, robot = camera.frame(), robot > 0
        blanked = detect(frame, robot=robot)
        for colour in ((217, 20, 20), (20, 166, 38), (0, 0, 0)):
            painted = frame.copy()
            painted[robot] = colour
            again = detect(painted, robot=robot)
            assert (again.cells, again.problems) == (blanked.cells, blanked.problems), colour
        planner = REPO / "tests" / "golden" / "checkpoint.ckpt"
        with pytest.raises(EnvConfigError, match=r"is not allowed: not a train_perception\.py checkpoint"):
            build_detector("learned", scene, camera.calibration, str(planner), 0.9)
    finally:
        scene.close()


@pytest.mark.renders
@ON_THE_TINY_RUN
def test_a_killed_train_perception_run_resumes_into_the_same_run(tiny_encoder, tmp_path):
    """kill -9 once the first epoch's last.ckpt is written, then the same command with resume=true: one MLflow run,
    FINISHED, every epoch's val curve point once, its test scores and its logged encoder. On the fixture's frames
    (the cache) and store, so that no frame is rendered again."""
    import time

    tmp, client, _ = tiny_encoder
    out = tmp_path / "out"
    args = [
        "trainer.max_epochs=4",
        f"paths.cache_dir={tmp / 'cache'}",
        f"paths.mlruns_dir={tmp / 'mlruns'}",
        f"paths.resume_search_dirs=[{tmp_path}]",
    ]
    first = subprocess.Popen(
        _tiny_command(tmp_path, *args), cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.monotonic() + 300
    while not (out / "checkpoints" / "last.ckpt").exists():  # Lightning writes it whole (fsspec's transaction)
        assert first.poll() is None and time.monotonic() < deadline, "no last.ckpt before the run ended"
        time.sleep(0.05)
    assert first.poll() is None, "the run ended before it could be killed"
    first.kill()
    first.wait()
    _tiny_run(tmp_path, *args, "resume=true")
    (experiment,) = [e for e in client.search_experiments() if e.name == "swap-cubes-perception"]
    (run,) = client.search_runs([experiment.experiment_id], f"tags.output_dir = '{out}'")
    assert run.info.status == "FINISHED" and "resumed_by" in run.data.tags
    assert [m.step for m in client.get_metric_history(run.info.run_id, "val/frame_acc")] == [0, 1, 2, 3]
    assert {"nominal/frame_acc", "randomised/frame_acc", "arm/frame_acc"} <= set(run.data.metrics)
    assert run.data.tags["encoder_model"].startswith("models:/")


def test_a_bad_train_perception_value_is_one_line_and_exit_2(tmp_path):
    """A robot that is not one, six cubes, a colour gain of 2 and a confidence of 0: each is refused before
    any frame is rendered or run is opened (in-process), and through the command in one line with exit 2."""
    from src.config.errors import ConfigError
    from src.training.checks import check_perception_config

    for bad, named in (
        ("data.source.robots=[Robbie]", "data.source.robots=['Robbie'] is not allowed; give a list of robots from"),
        ("data.source.cubes=6", "data.source.cubes=6 is not allowed; give 2 to 5 cubes"),
        ("model.augmentation.gain=2", "model.augmentation.gain=2 is not allowed; give a number from 0 to 0.5"),
        ("model.min_confidence=0", "model.min_confidence=0 is not allowed; it must be a number in (0, 1]"),
    ):
        with pytest.raises(ConfigError, match=named.replace("[", r"\[").replace("(", r"\(")):
            check_perception_config(compose_train([bad], tmp_path, config_name="train_perception"))
    command = _tiny_command(tmp_path, "data.source.robots=[Robbie]")
    line = one_line_error(subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=600))
    assert line == (
        "error: data.source.robots=['Robbie'] is not allowed; give a list of robots from: "
        "Panda, Baxter, UR5e, Kinova3, Sawyer"
    )
    assert not (tmp_path / "mlruns").exists() and not (tmp_path / "cache").exists()
