"""What an action did: the one event vocabulary of the world, the batched world, the generator and the arm."""

from __future__ import annotations

from enum import IntEnum


class Event(IntEnum):
    """The outcome of one decision.

    The integer values are what arrays store (`src.task.batch_world`, the generator's ``event`` column);
    ``label`` is what reports, summaries and ``episodes.jsonl`` write.
    """

    OK = 0
    PICK_SLIP = 1  # an injected failure: the pick slipped, the gripper stays empty
    MISPLACE = 2  # an injected failure: the cube landed near its target, not on it
    INVALID = 3  # impossible in the state (pick while holding, place while empty or onto the other cube)
    PHYSICAL_FAILURE = 4  # the arm only: a primitive failed in the simulator with nothing injected
    CARRY_DROP = 5  # an injected failure: the cube slipped from the gripper on the way to its target

    @property
    def label(self) -> str:
        return self.name.lower()


# The failures that are injected on purpose, with a rate (`FailureModel`), in every env.
INJECTED_FAILURES = (Event.PICK_SLIP, Event.MISPLACE, Event.CARRY_DROP)
