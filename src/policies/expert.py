"""The generator's expert behind the policy contracts: the oracle baseline, one episode or N at once."""

from __future__ import annotations

import numpy as np

from src.task import batch_world as bw
from src.task import world
from src.task.decision import Decision
from src.task.observation import validate_observation


class ExpertPolicy:
    """`world.expert_action` from observations alone.

    It remembers the start cells from the first observation and which cube it picked last, which is
    all `world.expert_action` needs beyond the observation.
    """

    def __init__(self, grid_size: int = 10):
        self.grid_size = grid_size
        self.reset()

    def reset(self) -> None:
        self._starts = None
        self._last_pick = world.NONE

    def act(self, obs: dict) -> Decision:
        ax, ay, bx, by, grip, tx, ty = validate_observation(obs, self.grid_size)
        if self._starts is None:
            self._starts = ((ax, ay), (bx, by))
        held = self._last_pick if grip else world.NONE
        state = world.WorldState(self.grid_size, (ax, ay), (bx, by), (tx, ty), *self._starts, held=held)
        action, place = world.expert_action(state)
        if action in (world.PICK_A, world.PICK_B):
            self._last_pick = world.CUBE_A if action == world.PICK_A else world.CUBE_B
        if action == world.PLACE:
            return Decision("Place", *place)
        return Decision(world.ACTIONS[action])


class BatchExpert:
    """`ExpertPolicy` for N episodes (a `BatchPolicy`): the start cells from the first observation and the
    last pick are all it remembers beyond each observation."""

    def __init__(self, grid_size: int = 10):
        self.grid_size = grid_size

    def reset(self, n: int) -> None:
        self.a0 = self.b0 = None
        self.last_pick = np.full(n, world.NONE)

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = self.grid_size
        a, b, t = obs[:, 0] * g + obs[:, 1], obs[:, 2] * g + obs[:, 3], obs[:, 5] * g + obs[:, 6]
        if self.a0 is None:
            self.a0, self.b0 = a.copy(), b.copy()
        held = np.where(obs[:, 4] == 1, self.last_pick, world.NONE)
        state = bw.BatchState(g, a, b, t, self.a0, self.b0, held)
        action, place = bw.expert_actions(state)
        picks = (action == world.PICK_A) | (action == world.PICK_B)
        self.last_pick = np.where(picks, np.where(action == world.PICK_A, world.CUBE_A, world.CUBE_B), self.last_pick)
        return action, state.xy(place)

    def keep(self, mask: np.ndarray) -> None:
        self.a0, self.b0, self.last_pick = self.a0[mask], self.b0[mask], self.last_pick[mask]
