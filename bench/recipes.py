"""The recipes users should train, as a user runs them: `fast` (time to val/action_acc >= 0.973) and `robust`
(whole train.py, then closed-loop success over 10,000 batched grid episodes). About 3 minutes."""

from __future__ import annotations

from bench.common import Recorder
from bench.full_runs import recipe_rows

GROUPS = ("recipes",)


def run(record: Recorder) -> None:
    recipe_rows(record, "recipes", ("fast", "robust"))
