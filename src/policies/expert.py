"""The generator's expert behind the policy contracts: the oracle baseline, one episode or N at once."""

from __future__ import annotations

import numpy as np

from src.task import batch_world as bw
from src.task import world
from src.task.decision import Decision
from src.task.observation import validate_cubes_observation, validate_observation
from src.task.spec import MAX_CUBES, MIN_CUBES, ObsLayout, TaskSpec


class ExpertPolicy:
    """`world.expert_action` from observations alone.

    For the swap it remembers the start cells from the first observation and which cube it picked last, which is
    all `world.swap_expert_action` needs beyond the observation; a permute task's observation has all that
    `world.chain_expert_action` needs (the goals, the held cube).
    """

    def __init__(self, grid_size: int = 10, task: TaskSpec | None = None):
        self.grid_size = grid_size
        self.task = task or TaskSpec()
        self.reset()

    def reset(self) -> None:
        self._starts = None
        self._last_pick = world.NONE

    def act(self, obs: dict) -> Decision:
        if not self.task.is_swap:
            validate_cubes_observation(obs, self.grid_size, self.task.n_temps, (MIN_CUBES, MAX_CUBES))
            cubes, goals = [tuple(c) for c in obs["cubes"]], [tuple(c) for c in obs["goals"]]
            held = world.NONE if obs["held"] is None else int(obs["held"])
            state = world.WorldState(self.grid_size, tuple(cubes), tuple(goals), tuple(goals),
                                     tuple(tuple(t) for t in obs["temps"]), held)  # fmt: skip
            action, place = world.chain_expert_action(state)
            return Decision.of_action(action, place, swap=False)
        ax, ay, bx, by, grip, tx, ty = validate_observation(obs, self.grid_size)
        if self._starts is None:
            self._starts = ((ax, ay), (bx, by))
        held = self._last_pick if grip else world.NONE
        state = world.WorldState.swap(self.grid_size, (ax, ay), (bx, by), (tx, ty), *self._starts, held=held)
        action, place = world.swap_expert_action(state)
        if action in (world.PICK_A, world.PICK_B):
            self._last_pick = world.CUBE_A if action == world.PICK_A else world.CUBE_B
        return Decision.of_action(action, place)


class BatchExpert:
    """`ExpertPolicy` for N episodes (a `BatchPolicy`): for the swap, the start cells from the first observation and
    the last pick are all it remembers beyond each observation."""

    def __init__(self, grid_size: int = 10, task: TaskSpec | None = None):
        self.grid_size = grid_size
        self.task = task or TaskSpec()

    def reset(self, n: int) -> None:
        self.a0 = self.b0 = None
        self.last_pick = np.full(n, world.NONE)

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = self.grid_size
        if not self.task.is_swap:
            state = self._cubes_state(obs[:, :-1])
            action, place = bw.expert_actions(state, self.task)
            return action, state.xy(np.maximum(place, 0))
        a, b, t = obs[:, 0] * g + obs[:, 1], obs[:, 2] * g + obs[:, 3], obs[:, 5] * g + obs[:, 6]
        if self.a0 is None:
            self.a0, self.b0 = a.copy(), b.copy()
        held = np.where(obs[:, 4] == 1, self.last_pick, world.NONE)
        starts = np.stack([self.a0, self.b0], axis=1)
        state = bw.BatchState(
            g, np.stack([a, b], axis=1), starts, starts[:, ::-1], t[:, None], held, np.full(len(a), 2)
        )
        action, place = bw.expert_actions(state)
        picks = (action == world.PICK_A) | (action == world.PICK_B)
        self.last_pick = np.where(picks, np.where(action == world.PICK_A, world.CUBE_A, world.CUBE_B), self.last_pick)
        return action, state.xy(np.maximum(place, 0))

    def _cubes_state(self, obs: np.ndarray) -> bw.BatchState:
        """A permute layout's rows [N, width] as a `BatchState` (the goals stand in for the starts: the same cells)."""
        g = self.grid_size
        layout = ObsLayout.of_width(obs.shape[1], self.task.n_temps)
        k, t = layout.slots, layout.n_temps

        def flat(pairs):  # [N, 2m] -> [N, m], -1 for absent
            xy = pairs.reshape(len(pairs), -1, 2)
            return np.where(xy[..., 0] >= 0, xy[..., 0] * g + xy[..., 1], bw.ABSENT)

        cubes = flat(obs[:, : 2 * k])
        goals = flat(obs[:, layout.goal_column(0) :])
        temps = flat(obs[:, layout.temp_column(0) : layout.temp_column(0) + 2 * t])
        n = (cubes >= 0).sum(axis=1)
        return bw.BatchState(g, cubes, goals.copy(), goals, temps, obs[:, layout.held_column].astype(np.int64), n)

    def keep(self, mask: np.ndarray) -> None:
        if self.a0 is not None:
            self.a0, self.b0 = self.a0[mask], self.b0[mask]
        self.last_pick = self.last_pick[mask]
