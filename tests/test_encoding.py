"""Encoders: shapes, value ranges and the encode/decode round trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from src.data.encoding import ContinuousEncoder, DiscreteEncoder, build_encoder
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


@pytest.mark.parametrize("cls", [DiscreteEncoder, ContinuousEncoder])
def test_single_observation_path_matches_the_batch_encoder(cls):
    rng = np.random.default_rng(1)
    obs = np.concatenate([run_expert_episode(10, rng, FailureModel(0.3, 0.3, 0.1)).obs for _ in range(20)])
    enc = cls(10)
    batch = enc.encode(torch.from_numpy(obs.astype(np.int64))).double().numpy()
    for row, expected in zip(obs, batch, strict=True):
        assert np.allclose(enc.encode_one(tuple(int(v) for v in row)), expected)
