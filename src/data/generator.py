"""The expert dataset generator: seeded episodes of (observation, target) pairs.

An episode is the expert acting in `src.task.world` until it says End. Each timestep pairs the
observation the robot sees with the expert's decision (action, and the place cell on Place steps).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from src.task import batch_world as bw
from src.task import world
from src.task.events import Event
from src.task.spec import TaskSpec, layout_of
from src.task.world import END, FailureModel, WorldState

SWAP = TaskSpec()

NO_PLACE = -1  # place target on non-Place steps (and on padding)
PAD_ACTION = -1  # action target on padding


@dataclass
class Episode:
    """One expert episode of length T.

    obs: [T, F] int, the task's `ObsLayout` (the swap's 7 `world.OBS_FIELDS`); action: [T] int; place: [T, 2] int (-1 off Place);
    event: [T] int (outcome of that step's action, an `Event` value); disturbed: [T] bool (a
    disturbance happened after that step); final: the state after End.
    """

    obs: np.ndarray
    action: np.ndarray
    place: np.ndarray
    event: np.ndarray
    disturbed: np.ndarray
    final: WorldState

    def __len__(self) -> int:
        return len(self.action)


def run_expert_episode(
    grid_size: int, rng: np.random.Generator, failures: FailureModel, max_steps: int = 10_000, task: TaskSpec = SWAP
) -> Episode:
    """Roll the expert out from a fresh random start until End."""
    state = world.sample_initial_state(task, grid_size, rng)
    layout = layout_of(task)
    obs, actions, places, events, disturbed = [], [], [], [], []
    for _ in range(max_steps):
        obs.append(state.observation(layout))
        action, place = world.expert_action(state, task)
        actions.append(action)
        places.append(place if place is not None else (NO_PLACE, NO_PLACE))
        if action == END:
            events.append(Event.OK)
            disturbed.append(False)
            break
        state, event = world.apply_action(state, action, place, rng, failures)
        state, moved = world.disturb(state, rng, failures)
        events.append(event)
        disturbed.append(moved)
    else:  # pragma: no cover - the expert ends with probability 1; this guards the loop
        raise RuntimeError(f"expert did not finish within {max_steps} steps")
    return Episode(
        obs=np.asarray(obs, dtype=np.int16),
        action=np.asarray(actions, dtype=np.int16),
        place=np.asarray(places, dtype=np.int16),
        event=np.asarray(events, dtype=np.int8),
        disturbed=np.asarray(disturbed, dtype=bool),
        final=state,
    )


class LengthRangeError(RuntimeError):
    """Episodes of the asked lengths are too rare at these failure rates to draw ``n`` of them."""

    def __init__(self, n: int, min_len: int, max_len: int, kept: int, attempts: int):
        self.n, self.min_len, self.max_len, self.kept, self.attempts = n, min_len, max_len, kept, attempts
        super().__init__(f"could not draw {n} episodes of length {min_len}..{max_len} (kept {kept} of {attempts})")


def generate_episodes(
    n: int,
    grid_size: int,
    failures: FailureModel,
    seed: int | list[int],
    min_len: int = world.MIN_EPISODE_LEN,
    max_len: int = 30,
    task: TaskSpec = SWAP,
) -> list[Episode]:
    """``n`` expert episodes whose length lies in ``[min_len, max_len]`` (others are rejected)."""
    rng = np.random.default_rng(seed)
    episodes: list[Episode] = []
    attempts = 0
    while len(episodes) < n:
        attempts += 1
        if attempts > 1000 * max(n, 1) + 10_000:
            raise LengthRangeError(n, min_len, max_len, len(episodes), attempts)
        ep = run_expert_episode(grid_size, rng, failures, task=task)
        if min_len <= len(ep) <= max_len:
            episodes.append(ep)
    return episodes


def pad_episodes(
    episodes: list[Episode], length: int, width: int = world.OBS_DIM, pad: int = 0
) -> dict[str, np.ndarray]:
    """Stack episodes into padded arrays.

    Returns obs [N, L, width] int16 (padding ``pad``: `ObsLayout.pad_value`), action [N, L] int16 (padding -1),
    place [N, L, 2] int16 (-1 off Place and on padding), event [N, L] int8 and disturbed [N, L] bool (padding 0),
    lengths [N] int32.
    """
    n = len(episodes)
    obs = np.full((n, length, width), pad, dtype=np.int16)
    action = np.full((n, length), PAD_ACTION, dtype=np.int16)
    place = np.full((n, length, 2), NO_PLACE, dtype=np.int16)
    event = np.zeros((n, length), dtype=np.int8)
    disturbed = np.zeros((n, length), dtype=bool)
    lengths = np.zeros(n, dtype=np.int32)
    for i, ep in enumerate(episodes):
        t = len(ep)
        obs[i, :t] = ep.obs
        action[i, :t] = ep.action
        place[i, :t] = ep.place
        event[i, :t] = ep.event
        disturbed[i, :t] = ep.disturbed
        lengths[i] = t
    return {"obs": obs, "action": action, "place": place, "event": event, "disturbed": disturbed, "lengths": lengths}


# --- batched generator ------------------------------------------------------------------------------


def simulate_batch(
    n: int, grid_size: int, failures: FailureModel, rng: np.random.Generator, max_steps: int, task: TaskSpec = SWAP
) -> dict[str, np.ndarray]:
    """Run the expert in ``n`` episodes at once for up to ``max_steps`` decisions.

    Returns obs [n, max_steps, F], action [n, max_steps], place [n, max_steps, 2], event
    [n, max_steps], disturbed [n, max_steps] (padded as `pad_episodes` pads, past each episode's
    End), and lengths [n] (0 for an episode that did not say End within ``max_steps``).
    """
    g = grid_size
    layout = layout_of(task)
    obs = np.full((n, max_steps, layout.width), layout.pad_value, dtype=np.int16)
    action = np.full((n, max_steps), PAD_ACTION, dtype=np.int16)
    place = np.full((n, max_steps, 2), NO_PLACE, dtype=np.int16)
    event = np.zeros((n, max_steps), dtype=np.int8)
    disturbed = np.zeros((n, max_steps), dtype=bool)
    lengths = np.zeros(n, dtype=np.int32)
    s = bw.sample_initial_states(task, n, g, rng)
    live = np.arange(n)  # output rows of the episodes still running; `s` holds only their states
    for t in range(max_steps):
        a, p = bw.expert_actions(s, task)
        p_xy = np.where(p[:, None] >= 0, s.xy(np.maximum(p, 0)), NO_PLACE)
        obs[live, t] = s.observation(layout)
        action[live, t] = a
        place[live, t] = p_xy
        ended = a == END
        lengths[live[ended]] = t + 1
        go = ~ended
        if not go.any():
            break
        # Episodes that said End leave the batch (no action is applied, and no disturbance follows).
        s, a, p_xy, live = s.take(go), a[go], p_xy[go], live[go]
        u = rng.random((bw.step_draws(failures, s.slots), len(live)))
        s, ev = bw.apply_actions(s, a, p_xy, failures, u[0], u[1])
        s, moved = bw.disturb(s, failures, u[2:])
        event[live, t] = ev
        disturbed[live, t] = moved
    return {"obs": obs, "action": action, "place": place, "event": event, "disturbed": disturbed, "lengths": lengths}


def generate_padded_batched(
    n: int,
    grid_size: int,
    failures: FailureModel,
    seed: int | list[int],
    min_len: int = world.MIN_EPISODE_LEN,
    max_len: int = 30,
    task: TaskSpec = SWAP,
    chunk_cap: int = 16384,
) -> dict[str, np.ndarray]:
    """``n`` expert episodes of length ``min_len..max_len``, drawn many at a time, as padded arrays.

    The same distribution as `generate_episodes` + `pad_episodes` (the same dynamics and expert,
    see `src.task.batch_world`), but not the same episodes for a seed. Keys: obs, action, place,
    lengths as `pad_episodes`, plus event and disturbed per step.
    """
    rng = np.random.default_rng(seed)
    parts: list[dict[str, np.ndarray]] = []
    have, attempts, rate = 0, 0, 1.0
    while have < n:
        if attempts > 1000 * max(n, 1) + 10_000:
            raise LengthRangeError(n, min_len, max_len, have, attempts)
        # Size each round from the acceptance seen so far (deterministic for a seed).
        size = int(min(chunk_cap, (n - have) / max(rate, 1e-3) * 1.1 + 64))
        batch = simulate_batch(size, grid_size, failures, rng, max_len, task)
        keep = (batch["lengths"] >= min_len) & (batch["lengths"] <= max_len)
        attempts += size
        rate = max((have + int(keep.sum())) / attempts, 1e-3)
        take = np.flatnonzero(keep)[: n - have]
        parts.append({k: v[take] for k, v in batch.items()})
        have += len(take)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def generate_padded_reference(
    n: int,
    grid_size: int,
    failures: FailureModel,
    seed: int | list[int],
    min_len: int = world.MIN_EPISODE_LEN,
    max_len: int = 30,
    task: TaskSpec = SWAP,
) -> dict[str, np.ndarray]:
    """`generate_episodes` + `pad_episodes`: the reference generator's padded arrays."""
    episodes = generate_episodes(n, grid_size, failures, seed, min_len, max_len, task)
    layout = layout_of(task)
    return pad_episodes(episodes, max_len, layout.width, layout.pad_value)


# data.generator -> a function (n, grid_size, failures, seed, min_len, max_len, task) -> padded arrays.
GENERATORS = {"reference": generate_padded_reference, "batched": generate_padded_batched}
