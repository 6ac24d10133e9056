"""Episodes across processes (``eval.workers``): each worker builds its own env and policies once, and every
episode ``i`` is still ``env.reset(seed=[seed, i])``, so the results do not depend on the number of workers, nor on
a worker that died and whose episodes a new pool ran again."""

from __future__ import annotations

import logging
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from src.task.world import FailureModel

log = logging.getLogger(__name__)

# How many times one policy's episodes get a new pool after a worker died, before the error propagates: a
# worker killed from outside is replaced, one that crashes on every try (a broken env) is not retried forever.
MAX_POOL_RESTARTS = 3

_WORKER: dict = {}  # this worker process's env, policies and settings (set by `_init_worker`)


def _build_policy(builder: tuple, task):
    """A policy from its builder: ("checkpoint", path) or (baseline name, grid size)."""
    kind = builder[0]
    if kind == "checkpoint":
        from src.policies.lstm import Planner

        return Planner.from_checkpoint(builder[1])
    from src.policies.baselines import build_baseline

    return build_baseline(kind, builder[1], task)


def _init_worker(env_cfg: dict, grid_size: int, builders: dict, out_dir: str) -> None:
    import hydra
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)  # one process per core: the policies' NumPy steps stay on their own
    threadpool_limits(1)
    _WORKER.update(
        env=hydra.utils.instantiate(env_cfg, grid_size=grid_size, _convert_="all"),
        builders=builders,
        policies={},
        out_dir=Path(out_dir),
    )


def _episode(name: str, failures: FailureModel, max_steps: int, seed: int, i: int, filmed: bool) -> dict:
    from src.evaluation.recording import video_watch
    from src.evaluation.rollout import rollout_episode

    env = _WORKER["env"]
    if name not in _WORKER["policies"]:
        _WORKER["policies"][name] = _build_policy(_WORKER["builders"][name], getattr(env, "task", None))
    env.failures = failures
    watch = video_watch(env, _WORKER["out_dir"]) if filmed else None
    if watch is None:
        return rollout_episode(_WORKER["policies"][name], env, seed=[seed, i], max_steps=max_steps)
    with watch(i):
        return rollout_episode(_WORKER["policies"][name], env, seed=[seed, i], max_steps=max_steps)


class EpisodePool:
    """``workers`` spawned processes, each with the env ``env_cfg`` describes and the policies of ``builders``
    (name -> ("checkpoint", local path) | ("expert", grid size) | ("pddl",)), built on first use."""

    def __init__(self, workers: int, env_cfg: dict, grid_size: int, builders: dict, out_dir: Path):
        self.workers, self.initargs = workers, (env_cfg, grid_size, builders, str(out_dir))
        self.restarts = 0  # pools started again after a worker died, over this pool's life
        self._pool = self._start()

    def _start(self) -> ProcessPoolExecutor:
        # spawn, not fork: MuJoCo's renderer and torch's threads do not survive a fork.
        return ProcessPoolExecutor(
            self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker,
            initargs=self.initargs,
        )

    def episodes(self, name: str, failures: FailureModel, max_steps: int, seed: int, n: int, filmed: bool, first=0):
        """Episode dicts first..n-1 of policy ``name``, in order, as they finish.

        A worker that dies (killed, out of memory) breaks the whole pool; a new pool then runs the episodes not yet
        returned, with the same seeds, up to `MAX_POOL_RESTARTS` times."""
        done, restarts = first, 0
        while done < n:
            try:
                futures = [
                    self._pool.submit(_episode, name, failures, max_steps, seed, i, filmed) for i in range(done, n)
                ]
                for f in futures:
                    episode = f.result()
                    done += 1
                    yield episode
            except BrokenProcessPool:
                if restarts == MAX_POOL_RESTARTS:
                    raise
                restarts += 1
                self.restarts += 1
                log.warning("an episode worker died: a new pool runs episodes %d..%d of %s again", done, n - 1, name)
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = self._start()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
