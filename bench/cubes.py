"""N cubes (task=permute): the set network's decision latency, its batched closed loop, FF-Replan's plans and the
batched generator, at several cube counts."""

from __future__ import annotations

import statistics
import time

import numpy as np
import torch

from bench.common import Recorder

GROUPS = ("cubes",)
COUNTS = (2, 4, 5, 6)  # 5: the held-out count whose decision latency has a budget (docs/performance.md)


def _spec(n: int):
    from src.task.spec import TaskSpec

    return TaskSpec("permute", (n,), "derangement", 1)


def _set_planner():
    """An untrained planner of `experiment=permute`'s shape (its set encoder, 3 x 50 LSTM, heads, End gate) for 6
    cubes."""
    from src.data.encoding import SetEncoder
    from src.models.networks import SetRecurrentNet
    from src.policies.lstm import Planner
    from src.task.spec import TaskSpec

    torch.manual_seed(0)
    enc = SetEncoder(10, slots=6, failure_signal=True)
    net = SetRecurrentNet(
        enc.token_size, enc.global_size, 10, hidden_size=50, d_model=64, heads=4, encoder_layers=2, end_gate=True
    )
    return Planner(net, enc, task=TaskSpec("permute", (2, 3, 4, 5, 6), "derangement", 1))


def run(record: Recorder, calls: int = 5000) -> None:
    from threadpoolctl import threadpool_limits

    from src.data.generator import generate_padded_batched
    from src.evaluation.episodes import evaluate_batch
    from src.policies.lstm import BatchPlanner
    from src.policies.pddl import PDDLReplanner
    from src.task.observation import observation_dict
    from src.task.spec import TaskSpec
    from src.task.world import failure_model, min_episode_len, sample_initial_state

    torch.set_num_threads(1)
    threadpool_limits(1)
    planner = _set_planner()
    rng = np.random.default_rng(0)
    for n in COUNTS:
        obs = observation_dict(sample_initial_state(_spec(n), 10, rng), spec=_spec(n))
        planner.reset()
        for _ in range(200):
            planner.act(obs)
        lat = np.empty(calls)
        for i in range(calls):
            if i % 20 == 0:
                planner.reset()
            t0 = time.perf_counter_ns()
            planner.act(obs)
            lat[i] = time.perf_counter_ns() - t0
        record(
            "cubes",
            f"Planner.act latency, set network, {n} cubes, median / p99",
            f"{np.median(lat) / 1e3:.0f} / {np.percentile(lat, 99) / 1e3:.0f} us",
            "one thread; the recipe's shape, untrained",
        )

    failures = failure_model(0.2, misplace_radius=2, misplace_onto_special=True, carry_drop_p=0.05)
    batch = BatchPlanner(planner)
    for n in (4, 6):
        summary = evaluate_batch(batch, 2000, failures, 10, 50 * n, 0, _spec(n))
        record(
            "cubes",
            f"batched closed loop, set network (untrained), {n} cubes: episodes per second",
            f"{summary['episodes_per_s']:,.0f}/s",
            f"2000 episodes as one batch, {50 * n} steps at most; {summary['decisions_per_s']:,.0f} decisions/s; "
            "one thread",
        )

    for n in (4, 6):
        replanner, plans = PDDLReplanner(_spec(n)), []
        for _ in range(5):
            obs = observation_dict(sample_initial_state(_spec(n), 10, rng), spec=_spec(n))
            replanner.reset()
            t0 = time.perf_counter()
            replanner.act(obs)  # an episode's first decision makes its first plan
            plans.append(time.perf_counter() - t0)
        record(
            "cubes",
            f"FF-Replan: one Fast Downward plan, {n} cubes, median",
            f"{statistics.median(plans) * 1e3:.0f} ms",
            "5 episodes' first plans; the program's start included",
        )

    spec = TaskSpec("permute", (2, 3, 4), "derangement", 1)
    t0 = time.perf_counter()
    generate_padded_batched(20000, 10, failure_model(0.3), [0, 0], min_episode_len(spec), 80, task=spec)
    secs = time.perf_counter() - t0
    record(
        "cubes",
        "batched generator, 2 to 4 cubes: episodes per second (failure_p 0.3)",
        f"{20000 / secs:,.0f}/s",
        "20000 episodes of up to 80 steps",
    )
