"""Encoders: shapes, value ranges and the encode/decode round trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from src.data.encoding import ContinuousEncoder, DiscreteEncoder, build_encoder, with_start_cells
from src.data.generator import run_expert_episode
from src.task.world import FailureModel


@pytest.mark.parametrize("cls,size", [(DiscreteEncoder, 61), (ContinuousEncoder, 7)])
@pytest.mark.parametrize("grid", [10, 4])
def test_round_trip_on_expert_observations(cls, size, grid):
    rng = np.random.default_rng(0)
    obs = np.concatenate([run_expert_episode(grid, rng, FailureModel(0.3, 0.3, 0.1)).obs for _ in range(50)])
    enc = cls(grid)
    x = enc.encode(torch.from_numpy(obs.astype(np.int64)))
    assert x.shape == (len(obs), enc.input_size) and x.dtype == torch.float32
    if cls is DiscreteEncoder:
        assert enc.input_size == 6 * grid + 1
        assert (x.sum(-1) == 6 + torch.from_numpy(obs[:, 4]).float()).all()  # six one-hots + gripper bit
    else:
        assert enc.input_size == size and x.min() >= 0 and x.max() <= 1
    assert (enc.decode(x).numpy() == obs).all()


def test_unknown_encoding_is_rejected():
    with pytest.raises(ValueError, match="encoding must be one of"):
        build_encoder("foo", 10)


@pytest.mark.parametrize("start_cells", [False, True])
@pytest.mark.parametrize("cls", [DiscreteEncoder, ContinuousEncoder])
def test_single_observation_path_matches_the_batch_encoder(cls, start_cells):
    rng = np.random.default_rng(1)
    episodes = [run_expert_episode(10, rng, FailureModel(0.3, 0.3, 0.1)).obs for _ in range(20)]
    if start_cells:  # each step carries its episode's first ax, ay, bx, by, as with_start_cells appends them
        episodes = [with_start_cells(ep[None])[0] for ep in episodes]
        assert all((ep[:, -4:] == ep[0, :4]).all() for ep in episodes)
    obs = np.concatenate(episodes)
    enc = cls(10, start_cells=start_cells)
    assert enc.input_size == cls(10).input_size + (40 if cls is DiscreteEncoder else 4) * start_cells
    assert enc.config().get("start_cells", False) == start_cells
    batch = enc.encode(torch.from_numpy(obs.astype(np.int64))).double().numpy()
    for row, expected in zip(obs, batch, strict=True):
        assert np.allclose(enc.encode_one(tuple(int(v) for v in row)), expected)
