"""The baselines every evaluation may run beside a checkpoint, by their ``eval.baselines`` names."""

from __future__ import annotations

from src.policies.expert import ExpertPolicy
from src.task.spec import TaskSpec

# expert: the generator's expert (the oracle); pddl: FF-Replan over Fast Downward; open_loop: one plan made at the
# start and followed blind (the floor that shows what replanning and recovery buy).
BASELINES = ("expert", "pddl", "open_loop")


def build_baseline(name: str, grid_size: int, task: TaskSpec | None = None):
    """The baseline policy ``name`` for ``task`` (None: the swap) on a ``grid_size`` grid."""
    if name == "expert":
        return ExpertPolicy(grid_size, task)
    from src.policies.pddl import PDDLReplanner  # unified-planning takes a second to import

    return PDDLReplanner(task, replan=name != "open_loop")
