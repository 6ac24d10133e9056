"""`Decision`: one planner output, the argument of every env's ``step``."""

from __future__ import annotations

from dataclasses import dataclass

from src.task.world import ACTIONS


@dataclass(frozen=True)
class Decision:
    """``action`` is one of `world.ACTIONS`; ``x``/``y`` are set on Place only."""

    action: str
    x: int | None = None
    y: int | None = None

    @property
    def action_id(self) -> int:
        return ACTIONS.index(self.action)

    @property
    def place(self) -> tuple[int, int] | None:
        return None if self.x is None else (self.x, self.y)

    def __str__(self) -> str:
        return self.action + (f"{self.place}" if self.place else "")
