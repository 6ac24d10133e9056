"""The policy contracts every env and rollout loop relies on."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from src.task.decision import Decision


class Policy(Protocol):
    """One episode at a time: `reset` before an episode, then one `act` per decision."""

    def reset(self) -> None: ...

    def act(self, obs: dict) -> Decision:
        """``obs`` as `src.task.observation` describes it; a bad one raises ValueError."""
        ...


class BatchPolicy(Protocol):
    """N grid episodes at once (`src.evaluation.rollout.rollout_batch`).

    `reset` starts ``n`` episodes; `act` decides for the episodes still running, from their observations
    [N, 8] (`world.OBS_FIELDS`, then the code of the executor's last report, `src.task.observation.REPORTS`),
    returning action ids [N] and place cells [N, 2]; `keep` drops the rows of the episodes that have ended, so
    the next `act` gets only the rows where ``mask`` was True.
    """

    def reset(self, n: int) -> None: ...

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def keep(self, mask: np.ndarray) -> None: ...
