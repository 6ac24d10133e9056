"""Many seeded episodes of one policy in one condition, summarised: the step every evaluation repeats."""

from __future__ import annotations

import contextlib
from collections.abc import Callable

import numpy as np
from tqdm import tqdm

from src.envs.base import Env
from src.evaluation.rollout import rollout_batch, rollout_episode
from src.evaluation.summary import summarize_batch, summarize_episodes
from src.policies.base import BatchPolicy, Policy
from src.task.world import FailureModel


def evaluate_policy(
    policy: Policy,
    env: Env,
    episodes: int,
    failures: FailureModel,
    max_steps: int = 100,
    seed: int = 0,
    record: Callable[[dict], None] | None = None,
    progress: str | None = None,
    watch: Callable[[int], contextlib.AbstractContextManager] | None = None,
) -> dict:
    """The summary of ``episodes`` closed-loop episodes in ``env``.

    Episode ``i`` is ``env.reset(seed=[seed, i])``, so every policy, and every env, meets the same episodes.
    ``record`` gets each episode's dict; ``watch(i)``, if given, wraps episode ``i`` (a video recorder).
    """
    env.failures = failures
    results, latencies = [], []
    bar = tqdm(range(episodes), desc=progress, disable=progress is None, mininterval=1.0)
    for i in bar:
        with watch(i) if watch is not None else contextlib.nullcontext():
            ep = rollout_episode(policy, env, seed=[seed, i], max_steps=max_steps)
        ep["episode"] = i
        episode_latencies = ep.pop("latencies_ns")
        ep["latency_ns_median"] = float(np.median(episode_latencies))
        results.append(ep)
        latencies.append(episode_latencies)
        if record is not None:
            record(ep)
        bar.set_postfix(success=f"{sum(e['success'] for e in results)}/{len(results)}", refresh=False)
    return summarize_episodes(results, np.concatenate(latencies) if latencies else np.array([]))


def evaluate_batch(
    policy: BatchPolicy, episodes: int, failures: FailureModel, grid_size: int, max_steps: int = 100, seed: int = 0
) -> dict:
    """The summary of ``episodes`` grid episodes stepped as one batch (`rollout_batch`)."""
    return summarize_batch(rollout_batch(policy, episodes, failures, grid_size, max_steps, seed))
