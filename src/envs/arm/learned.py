"""The learned detector (``env/perception=learned``): the board encoder that ``train_perception.py`` trains
(`src.models.board_encoder`), read from its checkpoint, behind the same `Detection` as the colour detector. It reads
the board seen from above (`board_view`) through the camera's current pose: the board's markers' fit
(``env.perception.board=markers``, its default) or the model's calibration."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from src.envs.arm.perception import AMBIGUOUS, LABELS, OCCLUDED, Calibration, Detection, board_view
from src.envs.arm.scene import CUBE_LABELS, SwapCubes
from src.envs.base import EnvConfigError
from src.models.board_encoder import HIDDEN, UNREAD, UNSURE, BoardEncoderNet, read_cells

# The encoder's refusals in the detectors' words.
REASONS = {HIDDEN: OCCLUDED, UNSURE: AMBIGUOUS}


def load_encoder(path: str | Path) -> BoardEncoderNet:
    """The network of a ``train_perception.py`` checkpoint, in eval mode; `EnvConfigError` for a file that is not
    one (missing, unreadable, or another model's)."""
    import torch

    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        config = dict(ckpt["hyper_parameters"]["net_config"])
        target = config.pop("target")
        if target != f"{BoardEncoderNet.__module__}.{BoardEncoderNet.__name__}":
            raise ValueError(f"it holds a {target}")
        net = BoardEncoderNet(**config)
        net.load_state_dict({k.removeprefix("net."): v for k, v in ckpt["state_dict"].items()})
    except Exception as exc:  # torch and the dict lookups raise several types for a file that is not one
        raise EnvConfigError(
            f"env.perception.checkpoint={str(path)!r} is not allowed: not a train_perception.py checkpoint "
            f"({type(exc).__name__}: {exc}); give the best.ckpt of a train_perception.py run"
        ) from exc
    return net.eval()


class LearnedDetector:
    """Each cube's cell from the board encoder's classes: its own cell, or a refusal (the hidden class won:
    `OCCLUDED`; the best cell is less likely than ``min_confidence``: `AMBIGUOUS`). The frame is warped to the board
    seen from above through ``calibration``, the camera's pose (`calibrate`), as the encoder's training views were
    through the camera's true one."""

    # The robot's own pixels (`BoardCamera.robot_pixels`) are blanked before the encoder reads the frame: trained with
    # the arm in view as built, it took parts of the arm painted in a cube's colour for cubes (env/view=cluttered).
    uses_robot_pixels = True

    def __init__(self, scene: SwapCubes, calibration: Calibration, checkpoint: str, min_confidence: float):
        from src.policies.checkpoint import CheckpointError, resolve_checkpoint

        try:
            path = resolve_checkpoint(checkpoint)
        except CheckpointError as exc:
            raise EnvConfigError(f"env.perception.checkpoint: {exc}") from exc
        self.net = load_encoder(path)
        if self.net.grid_size != scene.grid_size:
            raise EnvConfigError(
                f"env.perception.checkpoint={str(checkpoint)!r} reads a {self.net.grid_size}x{self.net.grid_size} board,"
                f" not this {scene.grid_size}x{scene.grid_size} one; train one with data.source.grid_size"
            )
        labels = CUBE_LABELS[: self.net.cubes]
        if not set(scene.cube_labels) <= set(labels):
            raise EnvConfigError(
                f"env.perception.checkpoint={str(checkpoint)!r} reads {self.net.cubes} cubes ({', '.join(labels)}), "
                f"not this scene's {len(scene.cube_labels)}; train one with data.source.cubes={len(scene.cube_labels)}"
            )
        self.scene, self.labels, self.min_confidence = scene, labels, float(min_confidence)
        self.calibrate(calibration)

    def calibrate(self, calibration: Calibration) -> None:
        """Read the next frames through ``calibration``, the camera's pose."""
        self.calibration = calibration

    def __call__(self, frame: np.ndarray, labels=LABELS, robot: np.ndarray | None = None) -> Detection:
        import torch

        net = self.net
        if robot is not None and robot.any() and not robot.all():
            # Filled with the mean colour of the rest of the frame, 300 arm-in-view frames as built read 296 right (as
            # many as left unfilled, which read 51 of the same frames painted wrong); filled grey 293, black 282.
            frame = frame.copy()
            frame[robot] = frame[~robot].mean(axis=0)
        view = board_view(frame, self.calibration, self.scene, net.cell_px, net.margin)
        with torch.no_grad():
            logits = net(torch.from_numpy(view[None]))
        n, det = self.scene.grid_size, Detection()
        cells, why = read_cells(logits, self.min_confidence)
        for k, label in enumerate(self.labels):
            if label not in labels:
                continue
            index = int(cells[0, k])
            if index == UNREAD:
                det.problems[label] = REASONS[why[0][k]]
                continue
            det.cells[label] = (index // n, index % n)
        return det
