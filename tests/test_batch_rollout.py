"""Batched grid rollouts: the same decisions as the one-episode planner, the same outcome rules."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from src.data.encoding import ContinuousEncoder, DiscreteEncoder
from src.envs.grid import GridWorld
from src.evaluation.episodes import evaluate_policy
from src.evaluation.rollout import OUTCOMES, rollout_batch
from src.evaluation.summary import summarize_batch
from src.models.networks import RecurrentNet
from src.policies.expert import BatchExpert, ExpertPolicy
from src.policies.lstm import BatchPlanner, Planner
from src.task import world
from src.task.decision import Decision
from src.task.world import FailureModel


def _planner(cell="lstm", encoder_cls=DiscreteEncoder, seed=0, start_cells=False):
    torch.manual_seed(seed)
    enc = encoder_cls(10, start_cells=start_cells)
    return Planner(RecurrentNet(enc.input_size, 10, cell=cell, hidden_size=16, num_layers=2), enc)


def _random_obs(rng, n):
    a = rng.integers(0, 10, (n, 2))
    b = (a + rng.integers(1, 9, (n, 2))) % 10
    return np.concatenate([a, b, rng.integers(0, 2, (n, 1)), rng.integers(0, 10, (n, 2))], axis=1)


@pytest.mark.parametrize("cell", ["lstm", "gru"])
@pytest.mark.parametrize("encoder_cls", [DiscreteEncoder, ContinuousEncoder])
@pytest.mark.parametrize("start_cells", [False, True])
def test_batch_planner_decides_as_the_planner_row_by_row(cell, encoder_cls, start_cells):
    """Five steps of 64 episodes, with rows dropped midway: every decision equals `Planner.act` (with
    ``start_cells``, each row's first observation stays its start cells after the drop)."""
    rng = np.random.default_rng(0)
    batch = BatchPlanner(_planner(cell, encoder_cls, start_cells=start_cells))
    singles = [_planner(cell, encoder_cls, start_cells=start_cells) for _ in range(64)]
    batch.reset(64)
    rows = np.arange(64)
    for step in range(5):
        obs = _random_obs(rng, len(rows))
        action, place = batch.act(obs)
        for j, i in enumerate(rows):
            ax, ay, bx, by, grip, tx, ty = (int(v) for v in obs[j])
            d = singles[i].act({"cube_a": (ax, ay), "cube_b": (bx, by), "gripper_full": bool(grip), "temp": (tx, ty)})
            assert d.action_id == action[j]
            if d.action == "Place":
                assert d.place == tuple(place[j])
        if step == 2:
            keep = rng.random(len(rows)) < 0.5
            batch.keep(keep)
            rows = rows[keep]


@pytest.mark.parametrize(
    "failures",
    [
        FailureModel(0.3, 0.3, 0.0),
        FailureModel(0.2, 0.2, 0.2),
        FailureModel(0.2, 0.2, 0.0, 2, True, carry_drop_p=0.1, disturb_goal_p=0.05),
    ],
    ids=["failures", "disturbances", "widened"],
)
def test_batch_expert_always_succeeds_and_recovers_every_failure(failures):
    r = summarize_batch(rollout_batch(BatchExpert(10), 3000, failures, seed=1))
    assert r["success_rate"] == 1.0
    assert r["injected_pick_slip"] > 0 and r["injected_misplace"] > 0
    assert (r["injected_carry_drop"] > 0) == (failures.carry_drop_p > 0)
    for kind in ("pick_slip", "misplace", "carry_drop"):
        assert r[f"recovered_{kind}"] == r[f"injected_{kind}"]
    assert r["failure_contexts"] == {} and r["failure_reasons"] == {}
    assert r["invalid_decisions"] == 0
    assert (r["disturbances"] > 0) == (failures.disturb_p + failures.disturb_goal_p > 0)


class _Always:
    """A batch policy with a fixed decision, to pin the outcome rules."""

    def __init__(self, action):
        self.action = action

    def reset(self, n):
        pass

    def act(self, obs):
        return np.full(len(obs), self.action), np.zeros((len(obs), 2), dtype=np.int64)

    def keep(self, mask):
        pass


def test_outcome_rules_match_the_sequential_rollout():
    end_now = rollout_batch(_Always(world.END), 50, FailureModel(), max_steps=20, seed=2)
    assert (end_now["outcome"] == OUTCOMES.index("premature_end")).all() and (end_now["steps"] == 1).all()
    never_end = rollout_batch(_Always(world.PICK_A), 50, FailureModel(), max_steps=20, seed=2)
    assert (never_end["outcome"] == OUTCOMES.index("timeout")).all() and (never_end["steps"] == 20).all()
    # After the first pick succeeds, every further PickA is impossible.
    assert (never_end["invalid"] >= 1).all() and not never_end["success"].any()


class _SloppyExpert:
    """The expert, except that each decision is End with probability ``q`` (sequential contract)."""

    def __init__(self, q, seed):
        self.expert, self.q, self.rng = ExpertPolicy(10), q, np.random.default_rng(seed)

    def reset(self):
        self.expert.reset()

    def act(self, obs):
        d = self.expert.act(obs)
        return Decision("End") if self.rng.random() < self.q else d


class _SloppyBatchExpert(BatchExpert):
    """`_SloppyExpert` for the batch contract."""

    def __init__(self, q, seed):
        super().__init__(10)
        self.q, self.rng = q, np.random.default_rng(seed)

    def act(self, obs):
        action, place = super().act(obs)
        return np.where(self.rng.random(len(obs)) < self.q, world.END, action), place


def _agree(batched, sequential, n_b, n_s, keys):
    for key in keys:
        p, q = batched[key], sequential[key]
        se = np.sqrt(max(p * (1 - p), 1e-3) / n_b + max(q * (1 - q), 1e-3) / n_s)
        assert abs(p - q) < 5 * se, (key, p, q)


def test_batched_and_sequential_evaluators_agree_in_distribution():
    """Same success / premature-End / timeout rates, within 5 standard errors: for an expert that
    sometimes quits early (success ~0.6, so failures and recoveries matter) and for an untrained
    network (a mix of premature Ends and timeouts)."""
    failures = FailureModel(0.2, 0.2, 0.1)
    keys = ("success_rate", "premature_end_rate", "timeout_rate")
    batched = summarize_batch(rollout_batch(_SloppyBatchExpert(0.05, 0), 20_000, failures, seed=4))
    sequential = evaluate_policy(_SloppyExpert(0.05, 1), GridWorld(10), 2000, failures, seed=4)
    assert 0.4 < batched["success_rate"] < 0.8
    _agree(batched, sequential, 20_000, 2000, keys)
    # Where the failed episodes first left the expert's path: the same shares after each kind of step.
    shares = []
    for summary in (batched, sequential):
        failed = sum(summary["failure_contexts"].values())
        assert failed == summary["episodes"] - round(summary["success_rate"] * summary["episodes"])
        shares.append({k: v / failed for k, v in summary["failure_contexts"].items()})
    assert set(shares[0]) == set(shares[1]) == {"start", "ok", "pick_slip", "misplace", "disturbance"}
    n_b, n_s = (round((1 - r["success_rate"]) * r["episodes"]) for r in (batched, sequential))
    _agree(shares[0], shares[1], n_b, n_s, list(shares[0]))
    planner = _planner(seed=3)
    batched = summarize_batch(rollout_batch(BatchPlanner(planner), 4000, failures, max_steps=12, seed=4))
    sequential = evaluate_policy(planner, GridWorld(10), 400, failures, max_steps=12, seed=4)
    assert 0.05 < batched["premature_end_rate"] < 0.95
    _agree(batched, sequential, 4000, 400, keys)
