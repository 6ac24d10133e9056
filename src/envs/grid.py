"""The symbolic grid world in closed loop: the generator's dynamics, one planner decision at a time.

It steps `src.task.world` (the generator's transition, failure and disturbance code), so a planner
meets exactly the world its training data came from.
"""

from __future__ import annotations

import numpy as np

from src.envs.base import StepInfo
from src.task import world
from src.task.decision import Decision
from src.task.observation import observation_dict, report_of
from src.task.spec import TaskSpec, as_spec
from src.task.world import FailureModel, WorldState


class GridWorld:
    """Seeded cubes world (an `Env`) of ``task`` (the swap by default). ``reset(seed)`` starts an episode;
    ``step(decision)`` applies one."""

    name = "grid"

    def __init__(self, grid_size: int = 10, failures: FailureModel | None = None, seed: int | None = None, task=None):
        self.grid_size = grid_size
        self.task: TaskSpec = as_spec(task)
        self.failures = failures or FailureModel()
        self.rng = np.random.default_rng(seed)
        self.state: WorldState | None = None

    def reset(self, seed=None) -> dict:
        """New episode (cells as the generator samples them); returns the first observation."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.state = world.sample_initial_state(self.task, self.grid_size, self.rng)
        return observation_dict(self.state, spec=self.task)

    def step(self, decision: Decision) -> tuple[dict, StepInfo]:
        """Apply the decision, then maybe a disturbance (none after End)."""
        action = decision.action_id
        self.state, event = world.apply_action(self.state, action, decision.place, self.rng, self.failures)
        done = action == world.END
        disturbed = False
        if not done:
            self.state, disturbed = world.disturb(self.state, self.rng, self.failures)
        info = StepInfo(event=event, disturbed=disturbed, done=done, success=done and self.state.is_solved())
        return observation_dict(self.state, report_of(event, action), self.task), info

    def close(self) -> None:
        pass
