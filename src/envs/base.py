"""The environment contract: the grid world and the arm both follow it, and one rollout loop drives both."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from src.task.decision import Decision
from src.task.events import Event
from src.task.world import FailureModel, WorldState


class EnvConfigError(ValueError):
    """An env that cannot be built as asked (an unknown robot, a grid off the table or out of the arm's reach);
    the message is one line naming the setting to change."""


@dataclass
class StepInfo:
    """What one `Env.step` did.

    ``event``: the action's outcome; ``disturbed``: a person moved a cube after it; ``done``: the decision was
    End; ``success``: End with the swap complete; ``abort``: why the episode cannot go on (the arm only: a
    tipped or lost cube, a simulator error), else None; ``extras``: env-specific detail (the arm: the
    primitive's name, wall and simulated seconds, and the reason a primitive failed).
    """

    event: Event
    disturbed: bool = False
    done: bool = False
    success: bool = False
    abort: str | None = None
    extras: dict = field(default_factory=dict)


class Env(Protocol):
    """A seeded swap-cubes episode, one decision at a time.

    ``reset(seed)`` lays out a new episode from ``np.random.default_rng(seed)``, the same layout in every env
    for the same seed, and returns the first observation (`src.task.observation`). ``step`` applies one
    decision, with failures drawn from ``failures`` and that same generator. ``state`` is the true state
    (start cells and the held cube included), which the expert needs to say what it would have done.
    """

    name: str
    grid_size: int
    failures: FailureModel

    @property
    def state(self) -> WorldState: ...

    def reset(self, seed=None) -> dict: ...

    def step(self, decision: Decision) -> tuple[dict, StepInfo]: ...

    def close(self) -> None: ...
