"""LightningDataModule of labelled camera frames for the learned board encoder (``train_perception.py``).

The frames come from ``source``, a callable the config builds (`src.envs.arm.frames.FrameSource`: the simulator
renders them), so that this package needs nothing from the environments. Splits are cached as the planner's data
are (`src.data.cache`), keyed by the source's settings, the split's own variation and its seed:

- ``train`` and ``val``: the source's mix of nominal, randomised, arm-in-view and one-cube-lifted frames;
- ``nominal``: the arm away, nothing randomised, both cubes on the board; ``randomised``: the same, every frame
  randomised; ``arm``: the arm over the board in every frame (half randomised). These three are the test splits.
"""

from __future__ import annotations

from collections.abc import Callable

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from src.config.errors import ConfigError
from src.data.cache import config_key, load_or_build

SPLITS = ("train", "val", "nominal", "randomised", "arm")
TEST_SPLITS = SPLITS[2:]
_SPLIT_STREAM = {name: 100 + i for i, name in enumerate(SPLITS)}  # independent of the planner's streams
# How each split varies the frames; None: the source's own mix.
_SPLIT_MIX = {
    "train": None,
    "val": None,
    "nominal": {"randomized_p": 0.0, "arm_p": 0.0, "lifted_p": 0.0},
    "randomised": {"randomized_p": 1.0, "arm_p": 0.0, "lifted_p": 0.0},
    "arm": {"randomized_p": 0.5, "arm_p": 1.0, "lifted_p": 0.0},
}


class Frames(Dataset):
    def __init__(self, arrays: dict[str, np.ndarray]):
        self.images = torch.from_numpy(np.ascontiguousarray(arrays["images"]))
        self.labels = torch.from_numpy(arrays["labels"].astype(np.int64))

    def __len__(self) -> int:
        return len(self.labels)

    def __getitem__(self, i):
        return {"images": self.images[i], "labels": self.labels[i]}


def view_side(settings: dict) -> int:
    """Pixels a side of the stored board views of a frame source's ``settings``."""
    return (settings["grid_size"] + 2 * settings["margin"]) * settings["cell_px"]


def frames_problem(arrays: dict[str, np.ndarray], n: int, side: int, cubes: int, classes: int) -> str | None:
    """What is wrong with a split's arrays (from a cache file), or None."""
    images, labels = arrays.get("images"), arrays.get("labels")
    if images is None or labels is None:
        return "it lacks images or labels"
    if images.dtype != np.uint8 or images.shape != (n, side, side, 3):
        return f"images are {images.dtype} {images.shape}, not uint8 {(n, side, side, 3)}"
    if labels.shape != (n, cubes) or labels.min(initial=0) < 0 or labels.max(initial=0) >= classes:
        return f"labels must be (n, {cubes}) in [0, {classes})"
    return None


class FrameDataModule(L.LightningDataModule):
    def __init__(
        self,
        source: Callable[..., dict[str, np.ndarray]],
        n_train: int = 6000,
        n_val: int = 500,
        n_test: int = 2000,
        n_arm: int = 500,
        batch_size: int = 64,
        eval_batch_size: int = 500,
        seed: int = 0,
        cache_dir: str | None = None,
    ):
        super().__init__()
        self.source = source
        self.sizes = {"train": n_train, "val": n_val, "nominal": n_test, "randomised": n_test, "arm": n_arm}
        self.batch_size, self.eval_batch_size = batch_size, eval_batch_size
        self.seed, self.cache_dir = seed, cache_dir
        self.splits: dict[str, Frames] = {}
        self.cache_status: dict[str, str] = {}
        self.datasets: dict[str, dict] = {}  # what an MLflow dataset input records, per split

    def split_config(self, split: str) -> dict:
        return {
            "frames": self.source.settings(),
            "split": split,
            "n": self.sizes[split],
            "mix": _SPLIT_MIX[split],
            "seed": [self.seed, _SPLIT_STREAM[split]],
        }

    def arrays(self, split: str) -> dict[str, np.ndarray]:
        config = self.split_config(split)

        def build():
            return self.source(config["n"], config["seed"], **(config["mix"] or {}))

        arrays, status = load_or_build(self.cache_dir, config, build)
        settings = config["frames"]
        classes = settings["grid_size"] ** 2 + 1
        problem = frames_problem(arrays, config["n"], view_side(settings), settings["cubes"], classes)
        if problem and status == "hit":
            path = f"{self.cache_dir}/{config_key(config)}.npz"
            raise ConfigError(f"frame cache {path} ({split} split) is not allowed: {problem}; delete it to rebuild")
        if problem:
            raise RuntimeError(f"the frame source produced a bad {split} split: {problem}")
        self.cache_status[split] = status
        hidden = arrays["labels"] == classes - 1
        self.datasets[split] = {
            "features": arrays["labels"],
            "settings": {**settings, **(config["mix"] or {}), "seed": config["seed"]},
            "digest": config_key(config),
            "profile": {
                "frames": int(config["n"]),
                "randomized": int(arrays["randomized"].sum()),
                "arm_in_view": int(arrays["arm"].sum()),
                "hidden_cubes": int(hidden.sum()),
            },
        }
        return arrays

    def setup(self, stage: str | None = None) -> None:
        try:
            for split in SPLITS:
                if split not in self.splits:
                    self.splits[split] = Frames(self.arrays(split))
        finally:
            close = getattr(self.source, "close", None)  # the source's renderers, once every split is there
            if close is not None:
                close()

    def train_dataloader(self) -> DataLoader:
        generator = torch.Generator().manual_seed(self.seed)
        return DataLoader(self.splits["train"], batch_size=self.batch_size, shuffle=True, generator=generator)

    def val_dataloader(self) -> DataLoader:
        return DataLoader(self.splits["val"], batch_size=self.eval_batch_size)

    def test_dataloader(self) -> list[DataLoader]:
        return [DataLoader(self.splits[s], batch_size=self.eval_batch_size) for s in TEST_SPLITS]
