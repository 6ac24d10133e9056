"""`Decision`: one planner output, the argument of every env's ``step``."""

from __future__ import annotations

from dataclasses import dataclass

from src.task.world import ACTIONS, END, PLACE, pick_action

# What a permute task's planner says: pick a cube (``cube``), place the held one (``x``, ``y``), or End.
PERMUTE_ACTIONS = ("Pick", "Place", "End")


@dataclass(frozen=True)
class Decision:
    """``action`` is one of the swap's `world.ACTIONS` (PickA, PickB, Place, End) or ``Pick`` with ``cube`` set
    (any task); ``x``/``y`` are set on Place only."""

    action: str
    x: int | None = None
    y: int | None = None
    cube: int | None = None

    @property
    def action_id(self) -> int:
        if self.action == "Pick":
            return pick_action(self.cube)
        if self.action == "Place":
            return PLACE
        if self.action == "End":
            return END
        return ACTIONS.index(self.action)

    @property
    def place(self) -> tuple[int, int] | None:
        return None if self.x is None else (self.x, self.y)

    @classmethod
    def of_action(cls, action: int, place=None, swap: bool = True) -> Decision:
        """The decision an action id (and, for Place, its cell) stands for: the swap's names, or Pick(cube)."""
        if action == PLACE:
            return cls("Place", int(place[0]), int(place[1]))
        if action == END:
            return cls("End")
        if swap and action < 2:
            return cls(ACTIONS[action])
        return cls("Pick", cube=int(action if action < 2 else action - 2))

    def __str__(self) -> str:
        if self.action == "Pick":
            return f"Pick({self.cube})"
        return self.action + (f"{self.place}" if self.place else "")
