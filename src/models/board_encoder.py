"""The learned board encoder, the paper's "domain specific encoder" (Section V): a small CNN from the board seen
from above (the perception camera's frame warped through the camera's pose, `src.envs.arm.perception.board_view`) to
each cube's cell, trained by ``train_perception.py`` on rendered frames labelled by the simulator.

Each cube gets a classification over the grid's cells plus one class, `hidden_class`, for a cube the camera cannot
read (the arm hides it). `read_cells` turns the logits into cells or refusals; the detector
(`src.envs.arm.learned.LearnedDetector`) and the test metrics both read through it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import lightning as L
import torch
from torch import nn
from torch.nn import functional as F
from torchmetrics.classification import MulticlassCalibrationError

# Why `read_cells` gives a cube no cell.
HIDDEN, UNSURE = "hidden", "unsure"
UNREAD = -1  # a cell index meaning "no cell"


def hidden_class(grid_size: int) -> int:
    return grid_size * grid_size


class BoardEncoderNet(nn.Module):
    """Board views (N, side, side, 3) uint8, ``side = (grid_size + 2 * margin) * cell_px`` -> logits
    (N, cubes, grid_size**2 + 1), one row per cube (A, B, ...).

    Convolutions down to one feature vector per cell (three of stride 2, each with batch norm, the last one seeing a
    cell's neighbours); each cell's score for each cube is the same 1x1 convolution of its vector, so what is learned
    about a cube on one cell holds on every cell. A cube's hidden class scores the board's features max-pooled.
    """

    def __init__(self, grid_size: int = 10, cubes: int = 2, cell_px: int = 8, margin: int = 1, channels: int = 32):
        super().__init__()
        self.grid_size, self.cubes, self.cell_px, self.margin = int(grid_size), int(cubes), int(cell_px), int(margin)
        if self.cell_px != 8:
            raise ValueError(f"cell_px={cell_px}: the three stride-2 convolutions take a cell of 8 pixels to one")
        self.size = (self.grid_size + 2 * self.margin) * self.cell_px
        c = int(channels)

        def block(cin: int, cout: int, kernel: int, stride: int) -> list[nn.Module]:
            return [nn.Conv2d(cin, cout, kernel, stride=stride, padding=kernel // 2), nn.BatchNorm2d(cout), nn.ReLU()]

        self.trunk = nn.Sequential(
            *block(3, c, 5, 2), *block(c, 2 * c, 3, 2), *block(2 * c, 2 * c, 3, 2), *block(2 * c, 2 * c, 3, 1)
        )
        self.cells = nn.Conv2d(2 * c, self.cubes, 1)
        self.hidden = nn.Linear(2 * c, self.cubes)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.shape[1:] != (self.size, self.size, 3):
            raise ValueError(f"board views must be (N, {self.size}, {self.size}, 3), got {tuple(images.shape)}")
        x = images.permute(0, 3, 1, 2).float() / 255.0
        return self.logits(x)

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """Logits of float views (N, 3, side, side) in [0, 1]."""
        features = self.trunk(x)  # (N, 2c, grid + 2 margin, grid + 2 margin): one vector per cell
        m, n = self.margin, self.grid_size
        cells = self.cells(features[:, :, m : m + n, m : m + n]).flatten(2)  # (N, cubes, n * n), x-major
        hidden = self.hidden(features.amax(dim=(2, 3)))  # (N, cubes)
        return torch.cat([cells, hidden[..., None]], dim=-1)


def augment(images: torch.Tensor, shift_px: float, turn_deg: float, gain: float) -> torch.Tensor:
    """Float views (N, 3, side, side) in [0, 1] for training, each its own draw: moved by up to ``shift_px`` and
    turned by up to ``turn_deg`` (a markers' fit a pixel or two off the camera's true pose), and each colour channel
    scaled by 1 +- ``gain`` (lights and paint beyond the randomiser's draws)."""
    x = images.permute(0, 3, 1, 2).float() / 255.0
    n, side = x.shape[0], x.shape[-1]
    angle = torch.empty(n, device=x.device).uniform_(-1, 1) * math.radians(turn_deg)
    shift = torch.empty(n, 2, device=x.device).uniform_(-1, 1) * (2 * shift_px / side)  # in [-1, 1] coordinates
    cos, sin = angle.cos(), angle.sin()
    theta = torch.stack([torch.stack([cos, -sin, shift[:, 0]], -1), torch.stack([sin, cos, shift[:, 1]], -1)], 1)
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    x = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    scale = 1 + torch.empty(n, 3, 1, 1, device=x.device).uniform_(-gain, gain)
    return (x * scale).clamp(0, 1)


def read_cells(logits: torch.Tensor, min_confidence: float) -> tuple[torch.Tensor, list[list[str | None]]]:
    """Cell indices (N, 2), `UNREAD` where a cube is not read, and why not (`HIDDEN`: the hidden class won;
    `UNSURE`: the best cell's probability is below ``min_confidence``)."""
    probs = logits.softmax(-1)
    conf, best = probs.max(-1)
    hidden = best == logits.shape[-1] - 1
    unsure = ~hidden & (conf < min_confidence)
    cells = torch.where(hidden | unsure, torch.full_like(best, UNREAD), best)
    why = [
        [HIDDEN if h else UNSURE if u else None for h, u in zip(hrow, urow, strict=True)]
        for hrow, urow in zip(hidden.tolist(), unsure.tolist(), strict=True)
    ]
    return cells, why


def frame_outcomes(cells: torch.Tensor, labels: torch.Tensor, hidden: int) -> dict[str, torch.Tensor]:
    """Per frame: ``right`` (each cube read as its cell, and a hidden cube reported), ``wrong`` (a cube given a
    cell that is not its own, a hidden one included), ``unread`` (not wrong, but a visible cube not read)."""
    visible = labels != hidden
    wrong = ((cells != UNREAD) & (cells != labels)).any(-1)
    unread = (visible & (cells == UNREAD)).any(-1) & ~wrong
    return {"right": ~wrong & ~unread, "wrong": wrong, "unread": unread}


class BoardEncoderModule(L.LightningModule):
    """Cross-entropy over each cube's classes. Logs per epoch train/loss, and for val and each test split loss,
    cube_acc (classes right, per cube) and frame_acc (`frame_outcomes`' right), with wrong and unread rates at
    ``min_confidence``, and ece: the expected calibration error of each cube's best class (10 equal bins of
    confidence), how far its probability is from how often it is right. The checkpoint's hyper-parameters hold
    ``net_config``, what the detector rebuilds it from. ``augmentation`` (`augment`'s keywords; None: none) varies the
    training views only.
    """

    def __init__(
        self,
        net: BoardEncoderNet,
        optimizer: Callable[..., torch.optim.Optimizer],
        net_config: dict | None = None,
        min_confidence: float = 0.9,
        test_splits: tuple[str, ...] = ("test",),
        augmentation: dict | None = None,
    ):
        super().__init__()
        self.save_hyperparameters(ignore=["net", "optimizer"], logger=False)
        self.net = net
        self.optimizer_factory = optimizer
        self.min_confidence = float(min_confidence)
        self.test_splits = tuple(test_splits)
        self.augmentation = dict(augmentation) if augmentation else None
        classes = hidden_class(net.grid_size) + 1
        self.calibration = nn.ModuleDict(
            {split: MulticlassCalibrationError(classes, n_bins=10) for split in ("val", *self.test_splits)}
        )

    def forward(self, images):
        return self.net(images)

    def _loss(self, batch, train: bool = False):
        if train and self.augmentation:
            logits = self.net.logits(augment(batch["images"], **self.augmentation))
        else:
            logits = self.net(batch["images"])
        loss = F.cross_entropy(logits.flatten(0, 1), batch["labels"].long().flatten())
        return logits, loss

    def training_step(self, batch, batch_idx):
        _, loss = self._loss(batch, train=True)
        self.log("train/loss", loss, on_step=False, on_epoch=True, batch_size=len(batch["labels"]))
        return loss

    def _evaluate(self, batch, prefix: str, **log_kwargs) -> None:
        logits, loss = self._loss(batch)
        labels = batch["labels"].long()
        cells, _ = read_cells(logits, self.min_confidence)
        outcome = frame_outcomes(cells, labels, hidden_class(self.net.grid_size))
        n = len(labels)
        values = {
            "loss": loss,
            "cube_acc": (logits.argmax(-1) == labels).float().mean(),
            "frame_acc": outcome["right"].float().mean(),
            "wrong": outcome["wrong"].float().mean(),
            "unread": outcome["unread"].float().mean(),
        }
        for key, value in values.items():
            self.log(f"{prefix}/{key}", value, on_step=False, on_epoch=True, batch_size=n, **log_kwargs)
        calibration = self.calibration[prefix]
        calibration.update(logits.flatten(0, 1).softmax(-1), labels.flatten())
        self.log(f"{prefix}/ece", calibration, on_step=False, on_epoch=True, **log_kwargs)

    def validation_step(self, batch, batch_idx):
        self._evaluate(batch, "val")

    def test_step(self, batch, batch_idx, dataloader_idx: int = 0):
        self._evaluate(batch, self.test_splits[dataloader_idx], add_dataloader_idx=False)

    def configure_optimizers(self):
        return self.optimizer_factory(params=self.parameters())
