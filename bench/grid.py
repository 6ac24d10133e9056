"""Batched closed-loop grid rollouts (the evaluator's fast path)."""

from __future__ import annotations

import statistics

import torch

from bench.common import Recorder

GROUPS = ("grid",)


def run(record: Recorder, episodes: int = 4000) -> None:
    """Closed-loop grid rollouts with all episodes stepped as one batch (`src.evaluation.rollout.rollout_batch`)."""
    from threadpoolctl import threadpool_limits

    from src.data.encoding import DiscreteEncoder
    from src.evaluation.episodes import evaluate_batch
    from src.models.networks import RecurrentNet
    from src.policies.expert import BatchExpert
    from src.policies.lstm import BatchPlanner, Planner
    from src.task.world import FailureModel

    torch.set_num_threads(1)
    threadpool_limits(1)
    torch.manual_seed(0)
    enc = DiscreteEncoder(10)
    policies = {"expert": lambda: BatchExpert(10)}
    for hidden, label in ((50, "lstm3"), (128, "lstm3_wide")):
        net = RecurrentNet(enc.input_size, 10, hidden_size=hidden)
        policies[f"{label} (untrained)"] = lambda net=net: BatchPlanner(Planner(net, enc))
    for name, make in policies.items():
        runs = [evaluate_batch(make(), episodes, FailureModel(0.2, 0.2, 0.0), 10, seed=r) for r in range(3)]
        eps = statistics.median(r["episodes_per_s"] for r in runs)
        dec = statistics.median(r["decisions_per_s"] for r in runs)
        record(
            "grid",
            f"batched closed loop, {name}: episodes per second",
            f"{eps:,.0f}/s",
            f"{episodes} episodes as one batch; {dec:,.0f} decisions/s; one thread",
        )
