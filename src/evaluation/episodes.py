"""Many seeded episodes of one policy in one condition, summarised: the step every evaluation repeats."""

from __future__ import annotations

import contextlib
from collections.abc import Callable

import numpy as np
from tqdm import tqdm

from src.envs.base import Env
from src.evaluation.parallel import EpisodePool
from src.evaluation.rollout import rollout_batch, rollout_episode
from src.evaluation.summary import summarize_batch, summarize_episodes
from src.policies.base import BatchPolicy, Policy
from src.task.spec import TaskSpec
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
    pool: EpisodePool | None = None,
    name: str = "lstm",
    done: list[dict] | None = None,
    after_episode: Callable[[], None] | None = None,
) -> dict:
    """The summary of ``episodes`` closed-loop episodes in ``env``.

    Episode ``i`` is ``env.reset(seed=[seed, i])``, so every policy, and every env, meets the same episodes.
    ``record`` gets each episode's dict; ``watch(i)``, if given, wraps episode ``i`` (a video recorder). With a
    ``pool``, the episodes of policy ``name`` run in its worker processes, each with its own env; the results
    come back in episode order, the same as in one process. ``done``: episodes 0..k-1 as an interrupted
    evaluation recorded them; the others run from k (their latencies stand in as their recorded medians).
    ``after_episode()`` runs once each episode is recorded: a caller's check that may raise to stop there.
    """
    env.failures = failures
    results = list(done or [])[:episodes]
    latencies = [np.array([e["latency_ns_median"]]) for e in results]
    first = len(results)
    if pool is not None:
        stream = pool.episodes(name, failures, max_steps, seed, episodes, filmed=watch is not None, first=first)
    else:
        stream = (_one_episode(policy, env, i, max_steps, seed, watch) for i in range(first, episodes))
    bar = tqdm(stream, total=episodes, initial=first, desc=progress, disable=progress is None, mininterval=1.0)
    for i, ep in enumerate(bar, start=first):
        ep["episode"] = i
        episode_latencies = ep.pop("latencies_ns")
        ep["latency_ns_median"] = float(np.median(episode_latencies))
        results.append(ep)
        latencies.append(episode_latencies)
        if record is not None:
            record(ep)
        if after_episode is not None:
            after_episode()
        bar.set_postfix(success=f"{sum(e['success'] for e in results)}/{len(results)}", refresh=False)
    return summarize_episodes(results, np.concatenate(latencies) if latencies else np.array([]))


def _one_episode(policy: Policy, env: Env, i: int, max_steps: int, seed: int, watch) -> dict:
    with watch(i) if watch is not None else contextlib.nullcontext():
        return rollout_episode(policy, env, seed=[seed, i], max_steps=max_steps)


def evaluate_batch(
    policy: BatchPolicy,
    episodes: int,
    failures: FailureModel,
    grid_size: int,
    max_steps: int = 100,
    seed: int = 0,
    task: TaskSpec | None = None,
) -> dict:
    """The summary of ``episodes`` grid episodes of ``task`` stepped as one batch (`rollout_batch`)."""
    return summarize_batch(rollout_batch(policy, episodes, failures, grid_size, max_steps, seed, task))
