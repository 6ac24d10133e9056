"""The learned board encoder, the paper's "domain specific encoder" (Section V): a small CNN from the perception
camera's frame to each cube's cell, trained by ``train_perception.py`` on rendered frames labelled by the simulator.

Each cube gets a classification over the grid's cells plus one class, `hidden_class`, for a cube the camera cannot
read (the arm hides it). `read_cells` turns the logits into cells or refusals; the detector
(`src.envs.arm.learned.LearnedDetector`) and the test metrics both read through it.
"""

from __future__ import annotations

from collections.abc import Callable

import lightning as L
import torch
from torch import nn
from torch.nn import functional as F
from torchmetrics.classification import MulticlassCalibrationError

CUBES = ("A", "B")
# Why `read_cells` gives a cube no cell.
HIDDEN, UNSURE = "hidden", "unsure"
UNREAD = -1  # a cell index meaning "no cell"


def hidden_class(grid_size: int) -> int:
    return grid_size * grid_size


class BoardEncoderNet(nn.Module):
    """Frames (N, H, W, 3) uint8 -> logits (N, 2, grid_size**2 + 1), one row per cube.

    Four convolutions (three strided, each with batch norm) over the image and two coordinate channels (a cell is a place in the image), then per
    cube a 1x1 convolution to a few maps and a linear layer over them to the classes.
    """

    def __init__(self, grid_size: int = 10, size: int = 96, channels: int = 32, maps: int = 8):
        super().__init__()
        self.grid_size, self.size = int(grid_size), int(size)
        c = int(channels)

        def block(cin: int, cout: int, kernel: int, stride: int) -> list[nn.Module]:
            return [nn.Conv2d(cin, cout, kernel, stride=stride, padding=kernel // 2), nn.BatchNorm2d(cout), nn.ReLU()]

        self.trunk = nn.Sequential(
            *block(5, c, 5, 2), *block(c, 2 * c, 3, 2), *block(2 * c, 2 * c, 3, 2), *block(2 * c, 2 * c, 3, 1)
        )
        side = self.size
        for _ in range(3):  # the three stride-2 convolutions
            side = (side - 1) // 2 + 1
        self.maps = nn.Conv2d(2 * c, maps * len(CUBES), 1)
        self.heads = nn.ModuleList(nn.Linear(maps * side * side, hidden_class(grid_size) + 1) for _ in CUBES)
        ramp = torch.linspace(-1.0, 1.0, self.size)
        self.register_buffer("coords", torch.stack(torch.meshgrid(ramp, ramp, indexing="ij")), persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.shape[1:] != (self.size, self.size, 3):
            raise ValueError(f"frames must be (N, {self.size}, {self.size}, 3), got {tuple(images.shape)}")
        x = images.permute(0, 3, 1, 2).float() / 255.0
        x = torch.cat([x, self.coords.expand(x.shape[0], -1, -1, -1)], dim=1)
        maps = self.maps(self.trunk(x)).flatten(2)  # (N, 2 * maps, side * side)
        per_cube = maps.view(x.shape[0], len(CUBES), -1)
        return torch.stack([head(per_cube[:, k]) for k, head in enumerate(self.heads)], dim=1)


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
    ``net_config``, what the detector rebuilds it from.
    """

    def __init__(
        self,
        net: BoardEncoderNet,
        optimizer: Callable[..., torch.optim.Optimizer],
        net_config: dict | None = None,
        min_confidence: float = 0.9,
        test_splits: tuple[str, ...] = ("test",),
    ):
        super().__init__()
        self.save_hyperparameters(ignore=["net", "optimizer"], logger=False)
        self.net = net
        self.optimizer_factory = optimizer
        self.min_confidence = float(min_confidence)
        self.test_splits = tuple(test_splits)
        classes = hidden_class(net.grid_size) + 1
        self.calibration = nn.ModuleDict(
            {split: MulticlassCalibrationError(classes, n_bins=10) for split in ("val", *self.test_splits)}
        )

    def forward(self, images):
        return self.net(images)

    def _loss(self, batch):
        logits = self.net(batch["images"])
        loss = F.cross_entropy(logits.flatten(0, 1), batch["labels"].long().flatten())
        return logits, loss

    def training_step(self, batch, batch_idx):
        _, loss = self._loss(batch)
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
