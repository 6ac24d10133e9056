"""The arm: env build, numba JIT, and per-primitive and per-episode wall time through the one rollout loop."""

from __future__ import annotations

import statistics
import time

from bench.common import Recorder

GROUPS = ("robosuite",)


def run(record: Recorder, episodes: int = 3) -> None:
    try:
        from src.envs.arm.env import ArmEnv
    except ImportError as exc:  # pragma: no cover - robosuite is a pinned dependency
        record("robosuite", "not available", "-", str(exc))
        return
    from src.evaluation.rollout import rollout_episode
    from src.policies.expert import ExpertPolicy
    from src.task.world import FailureModel

    t0 = time.perf_counter()
    env = ArmEnv(robot="Panda", grid_size=10, failures=FailureModel(0.0, 0.0, 0.0))
    record("robosuite", "build the env (import + MJCF)", f"{time.perf_counter() - t0:.1f} s")
    policy = ExpertPolicy(10)
    try:
        eps = [rollout_episode(policy, env, seed=[0, i], max_steps=30) for i in range(episodes + 1)]
    finally:
        env.close()
    first, rest = eps[0], eps[1:]
    record(
        "robosuite",
        "first episode of a process",
        f"{first['wall_s']:.1f} s",
        "numba JIT; an empty numba cache (fresh venv) added ~13 s",
    )
    record(
        "robosuite",
        "swap episode without rendering, median",
        f"{statistics.median(e['wall_s'] for e in rest):.1f} s",
        f"{len(rest)} episodes, expert, no failures; goal <= 15 s",
    )
    for kind in ("pick", "place"):
        times = [t for e in rest for t in e["primitive_wall_s"].get(kind, [])]
        record("robosuite", f"{kind} primitive, median", f"{statistics.median(times):.2f} s")
    sim, wall = sum(e["sim_s"] for e in rest), sum(e["wall_s"] for e in rest)
    record("robosuite", "real-time factor (simulated / wall seconds)", f"{sim / wall:.2f}x")
