"""LightningDataModule: generated (cached) splits, encoded once into in-memory tensors.

Batches are padded tensors trimmed to the longest sequence in the batch, with masks; on CPU this
beats packed sequences, and in-memory indexing with no worker processes avoids loader overhead.
"""

from __future__ import annotations

import logging

import lightning as L
import numpy as np
import torch
from torch.utils.data import BatchSampler, DataLoader, Dataset, Sampler, SequentialSampler

from src.config.errors import ConfigError
from src.data.cache import config_key, load_or_build
from src.data.checks import split_problem
from src.data.encoding import Encoder, with_reports, with_start_cells
from src.data.generator import GENERATORS, LengthRangeError
from src.task.events import INJECTED_FAILURES
from src.task.spec import as_spec
from src.task.world import PLACE, FailureModel, failure_model, min_episode_len

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test", "long")
_SPLIT_STREAM = {name: i for i, name in enumerate(SPLITS)}  # independent RNG stream per split


def split_profile(arrays: dict[str, np.ndarray]) -> dict:
    """Episodes, steps, the length histogram and, where the cache holds events, failures per kind."""
    lengths = arrays["lengths"]
    values, counts = np.unique(lengths, return_counts=True)
    profile = {
        "episodes": int(len(lengths)),
        "steps": int(lengths.sum()),
        "length_histogram": {str(int(v)): int(c) for v, c in zip(values, counts, strict=True)},
    }
    if "event" in arrays:
        real = np.arange(arrays["event"].shape[1])[None, :] < lengths[:, None]
        for kind in INJECTED_FAILURES:
            profile[kind.label] = int(((arrays["event"] == kind) & real).sum())
    return profile


class SequenceBatches(Dataset):
    """Indexed by a list of episode ids; returns one padded, trimmed batch.

    Batch keys: obs [B, T, F] float, action [B, T] long (-1 on padding), place [B, T, 2] long
    (-1 off Place), mask [B, T] bool (real steps), place_mask [B, T] bool (Place steps).
    """

    def __init__(self, arrays: dict[str, np.ndarray], encoder: Encoder):
        obs = arrays["obs"]
        if encoder.failure_signal:
            obs = with_reports(obs, arrays["event"], arrays["action"])
        if encoder.start_cells:
            obs = with_start_cells(obs)
        self.obs = encoder.encode(torch.from_numpy(obs.astype(np.int64)))
        self.action = torch.from_numpy(arrays["action"].astype(np.int64))
        self.place = torch.from_numpy(arrays["place"].astype(np.int64))
        self.lengths = torch.from_numpy(arrays["lengths"].astype(np.int64))
        steps = torch.arange(self.action.shape[1])
        self.mask = steps[None, :] < self.lengths[:, None]
        self.place_mask = self.action == PLACE

    def __len__(self) -> int:
        return len(self.lengths)

    def __getitem__(self, idx) -> dict[str, torch.Tensor]:
        idx = torch.as_tensor(idx)
        t = int(self.lengths[idx].max())
        return {
            "obs": self.obs[idx, :t],
            "action": self.action[idx, :t],
            "place": self.place[idx, :t],
            "mask": self.mask[idx, :t],
            "place_mask": self.place_mask[idx, :t],
        }


class EpochShuffledBatches(Sampler[list[int]]):
    """Shuffled index batches whose order depends only on (seed, epoch).

    Lightning calls `set_epoch` before each epoch, so a run resumed from a checkpoint sees the same
    batches as an uninterrupted one, whatever the global RNG state.
    """

    def __init__(self, n: int, batch_size: int, seed: int):
        self.n, self.batch_size, self.seed, self.epoch = n, batch_size, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
        order = torch.randperm(self.n, generator=g).tolist()
        for i in range(0, self.n, self.batch_size):
            yield order[i : i + self.batch_size]

    def __len__(self) -> int:
        return (self.n + self.batch_size - 1) // self.batch_size


class RankShare(Sampler[list[int]]):
    """This process's share of each batch in multi-process training: ``batch[rank::world]``, so that a step of all
    processes together sees the batch one process would (``data.batch_size`` is the global batch). For training,
    a last batch smaller than ``world`` is left out by every process alike (they must step together)."""

    def __init__(self, batches: Sampler[list[int]], rank: int, world: int, training: bool):
        self.batches, self.rank, self.world, self.training = batches, rank, world, training

    def set_epoch(self, epoch: int) -> None:
        if hasattr(self.batches, "set_epoch"):
            self.batches.set_epoch(epoch)

    def _kept(self, size: int) -> bool:
        return size >= self.world if self.training else size > self.rank

    def __iter__(self):
        for batch in self.batches:
            if self._kept(len(batch)):
                yield batch[self.rank :: self.world]

    def __len__(self) -> int:
        return sum(self._kept(len(b)) for b in self.batches)


class ExpertDataModule(L.LightningDataModule):
    """The expert's episodes of ``task`` (a `TaskSpec` or its config; None: the swap): train/val/test splits of
    length <= ``maxlen`` and a long split of unseen lengths.

    The long split is drawn with its own failure and disturbance rates (``long_failure_p``,
    ``long_disturb_p``) and keeps only episodes of ``long_min_len``..``long_max_len`` steps, which
    by construction never occur in training (training keeps lengths <= ``maxlen``).
    """

    def __init__(
        self,
        encoder: Encoder,
        grid_size: int = 10,
        failure_p: float = 0.2,
        pick_fail_p: float | None = None,
        place_fail_p: float | None = None,
        disturb_p: float = 0.0,
        maxlen: int = 30,
        n_train: int = 3000,
        n_val: int = 500,
        n_test: int = 1000,
        n_long: int = 1000,
        long_min_len: int = 31,
        long_max_len: int = 100,
        long_failure_p: float = 0.5,
        long_disturb_p: float = 0.0,
        misplace_radius: int = 1,
        misplace_onto_special: bool = False,
        carry_drop_p: float = 0.0,
        disturb_goal_p: float = 0.0,
        batch_size: int = 4,
        eval_batch_size: int = 512,
        seed: int = 0,
        cache_dir: str | None = None,
        generator: str = "reference",
        task=None,
    ):
        super().__init__()
        if generator not in GENERATORS:
            raise ValueError(f"data.generator must be one of {list(GENERATORS)}, got {generator!r}")
        self.generator = generator
        self.task = as_spec(task)
        self.encoder = encoder
        self.grid_size = grid_size
        # Where failures put a cube (the widened model, `FailureModel`): the same for every split.
        wide = dict(
            misplace_radius=misplace_radius,
            misplace_onto_special=misplace_onto_special,
            carry_drop_p=carry_drop_p,
            disturb_goal_p=disturb_goal_p,
        )
        self.failures = failure_model(failure_p, pick_fail_p, place_fail_p, disturb_p, **wide)
        self.long_failures = failure_model(long_failure_p, disturb_p=long_disturb_p, **wide)
        self.maxlen = maxlen
        self.sizes = {"train": n_train, "val": n_val, "test": n_test, "long": n_long}
        self.long_range = (long_min_len, long_max_len)
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size
        self.seed = seed
        self.cache_dir = cache_dir
        self.splits: dict[str, SequenceBatches] = {}
        self.cache_status: dict[str, str] = {}
        # Per split, what an MLflow dataset input records: features, generator settings, digest, profile.
        self.datasets: dict[str, dict] = {}

    def split_config(self, split: str) -> dict:
        """Everything that determines a split's content (the cache key)."""
        long = split == "long"
        failures = self.long_failures if long else self.failures
        lo, hi = self.long_range if long else (min_episode_len(self.task), self.maxlen)
        extra = {} if self.generator == "reference" else {"generator": self.generator}  # reference keys unchanged
        if not self.task.is_swap:  # the swap's keys stay as they were before tasks existed
            extra["task"] = self.task.settings()
        return {
            **extra,
            "split": split,
            "n": self.sizes[split],
            "grid_size": self.grid_size,
            "failures": failures.settings(),
            "min_len": lo,
            "max_len": hi,
            "seed": [self.seed, _SPLIT_STREAM[split]],
        }

    def build_split(self, split: str) -> dict[str, np.ndarray]:
        c = self.split_config(split)
        generate = GENERATORS[self.generator]
        failures = FailureModel(**c["failures"])
        try:
            arrays = generate(c["n"], c["grid_size"], failures, c["seed"], c["min_len"], c["max_len"], task=self.task)
        except LengthRangeError as exc:  # the settings ask for lengths this failure rate (almost) never makes
            keys = ("data.long_min_len..data.long_max_len", "data.long_failure_p") if split == "long" else (
                "data.maxlen", "data.failure_p")  # fmt: skip
            raise ConfigError(
                f"{keys[0]}={exc.min_len}..{exc.max_len} is not allowed at failure rates pick "
                f"{failures.pick_fail_p:g}, place {failures.place_fail_p:g}: "
                f"{exc.kept} of {exc.attempts} episodes drawn had such a length, too few for the {split} split's "
                f"{exc.n}; widen the range or raise {keys[1]}"
            ) from exc
        return {k: arrays[k] for k in ("obs", "action", "place", "lengths", "event")}

    def arrays(self, split: str) -> dict[str, np.ndarray]:
        config = self.split_config(split)
        arrays, status = load_or_build(self.cache_dir, config, lambda: self.build_split(split))
        problem = split_problem(arrays, self.grid_size, self.task) if status == "hit" or __debug__ else None
        if problem and status == "hit":
            path = f"{self.cache_dir}/{config_key(config)}.npz"
            raise ConfigError(f"dataset cache {path} ({split} split) is not allowed: {problem}; delete it to rebuild")
        if problem:  # the generator's own output: a bug, not the user's input
            raise RuntimeError(f"the {self.generator} generator produced a bad {split} split: {problem}")
        self.cache_status[split] = status
        self.datasets[split] = {
            "features": arrays["obs"],
            "settings": config,
            "digest": config_key(config),
            "profile": split_profile(arrays),
        }
        return arrays

    def setup(self, stage: str | None = None) -> None:
        for split in SPLITS:
            if split not in self.splits:
                self.splits[split] = SequenceBatches(self.arrays(split), self.encoder)

    def _loader(self, split: str, batch_size: int, shuffle: bool) -> DataLoader:
        ds = self.splits[split]
        if shuffle:
            batches = EpochShuffledBatches(len(ds), batch_size, self.seed)
        else:
            batches = BatchSampler(SequentialSampler(ds), batch_size, drop_last=False)
        trainer = self.trainer
        if trainer is not None and trainer.world_size > 1:
            batches = RankShare(batches, trainer.global_rank, trainer.world_size, training=shuffle)
        # batch_size=None: the sampler yields index lists and the dataset builds each batch.
        return DataLoader(ds, batch_size=None, sampler=batches)

    def transfer_batch_to_device(self, batch, device, dataloader_idx):
        # Batches are built on the CPU: skip Lightning's walk over the dict when training there
        # (~0.1 ms of a ~3 ms step at batch 4).
        if device.type == "cpu":
            return batch
        return super().transfer_batch_to_device(batch, device, dataloader_idx)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", self.batch_size, shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", self.eval_batch_size, shuffle=False)

    def test_dataloader(self) -> list[DataLoader]:
        return [self._loader("test", self.eval_batch_size, False), self._loader("long", self.eval_batch_size, False)]
