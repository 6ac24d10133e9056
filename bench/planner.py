"""Decision latency of the online planner, and sequential closed-loop grid throughput."""

from __future__ import annotations

import statistics
import time

import numpy as np
import torch

from bench.common import Recorder

GROUPS = ("planner", "grid")


def run(record: Recorder, calls: int = 20000) -> None:
    from threadpoolctl import threadpool_limits

    from src.data.encoding import DiscreteEncoder
    from src.envs.grid import GridWorld
    from src.evaluation.episodes import evaluate_policy
    from src.models.networks import RecurrentNet
    from src.policies.expert import ExpertPolicy
    from src.policies.lstm import Planner
    from src.task.world import FailureModel

    torch.set_num_threads(1)
    threadpool_limits(1)
    torch.manual_seed(0)
    enc = DiscreteEncoder(10)
    for hidden, label in ((50, "lstm3 (50 units)"), (128, "lstm3_wide (128 units)")):
        planner = Planner(RecurrentNet(enc.input_size, 10, hidden_size=hidden), enc)
        obs = {"cube_a": (3, 4), "cube_b": (7, 1), "gripper_full": False, "temp": (0, 9)}
        planner.reset()
        for _ in range(500):
            planner.act(obs)
        lat = np.empty(calls)
        for i in range(calls):
            t0 = time.perf_counter_ns()
            planner.act(obs)
            lat[i] = time.perf_counter_ns() - t0
            if i % 50 == 0:
                planner.reset()
        record(
            "planner",
            f"act() latency, {label}, median / p99",
            f"{np.median(lat) / 1e3:.1f} / {np.percentile(lat, 99) / 1e3:.1f} us",
            "one thread; goal <= 100 us median",
        )

    # The same decision through nn.LSTM (one step, carried state, torch.inference_mode): the path
    # `act()` replaced with NumPy, for the ratio.
    for hidden, label in ((50, "lstm3 (50 units)"), (128, "lstm3_wide (128 units)")):
        net = RecurrentNet(enc.input_size, 10, hidden_size=hidden).eval()
        x1 = torch.from_numpy(enc.encode_one((3, 4, 7, 1, 0, 0, 9))).view(1, 1, -1)
        lat, state = np.empty(calls // 4), None
        with torch.inference_mode():
            for i in range(len(lat)):
                t0 = time.perf_counter_ns()
                a, px, py, state = net(x1, state)
                int(a[0, -1].argmax()), int(px[0, -1].argmax()), int(py[0, -1].argmax())
                lat[i] = time.perf_counter_ns() - t0
                if i % 50 == 0:
                    state = None
        record(
            "planner",
            f"one step through nn.LSTM (inference_mode), {label}, median",
            f"{np.median(lat) / 1e3:.1f} us",
            "one thread; what act() would cost without its NumPy path",
        )

    net = RecurrentNet(enc.input_size, 10)
    batch = 4096
    x = torch.zeros(batch, 1, enc.input_size)
    with torch.inference_mode():
        state, ts = None, []
        for _ in range(30):
            t0 = time.perf_counter()
            *_, state = net(x, state)
            ts.append(time.perf_counter() - t0)
    record(
        "planner",
        f"batched step, {batch} episodes at once (nn.LSTM, lstm3)",
        f"{batch / statistics.median(ts):,.0f} decisions/s",
        "one thread; what batched grid rollouts use",
    )

    # The expert finishes in ~9.4 decisions; the untrained LSTM wanders to the 100-step budget, so
    # decisions per second is the comparable figure.
    for name, policy in (("expert", ExpertPolicy(10)), ("lstm3 (untrained)", Planner(net, enc))):
        ts, decisions = [], 0.0
        for r in range(3):
            t0 = time.perf_counter()
            summary = evaluate_policy(policy, GridWorld(10), 300, FailureModel(0.2, 0.2, 0.0), seed=r)
            ts.append(time.perf_counter() - t0)
            decisions = summary["steps_mean"] * 300
        med = statistics.median(ts)
        record(
            "grid",
            f"closed-loop episodes per second, {name} policy",
            f"{300 / med:,.0f}/s",
            f"{decisions / med:,.0f} decisions/s; failure_p 0.2",
        )
