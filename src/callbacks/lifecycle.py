"""A training process that another Python process started ends when that process dies."""

from __future__ import annotations

import lightning as L

from src.config.parent import end_with_parent


class EndWithParentProcess(L.Callback):
    """`end_with_parent` from the trainer's setup on: in a ``ddp_spawn`` worker, the first point where the
    project's code runs. (A job of ``hydra/launcher=processes`` watches its parent from its first line.)"""

    def setup(self, trainer, pl_module, stage: str) -> None:
        end_with_parent()
