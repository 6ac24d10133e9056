"""Range checks of a split's arrays, where they enter training: a cache file read back, or a generator's output.

A cache whose checksum was recomputed after its labels were edited passes the checksum, so its values are checked
too: a label outside its head's range would train on garbage (or index past a buffer) instead of failing.
"""

from __future__ import annotations

import numpy as np

from src.task.events import Event
from src.task.spec import TaskSpec, layout_of
from src.task.world import PLACE, num_actions

KEYS = ("obs", "action", "place", "lengths", "event")


def split_problem(arrays: dict[str, np.ndarray], grid_size: int, task: TaskSpec | None = None) -> str | None:
    """What is wrong with a padded split of ``task`` (`src.data.generator.pad_episodes`' layout), in one line, or
    None."""
    layout = layout_of(task or TaskSpec())
    width = layout.width
    missing = [k for k in KEYS if k not in arrays]
    if missing:
        return f"it has no {missing} arrays; a split holds {list(KEYS)}"
    obs, action, place, lengths, event = (np.asarray(arrays[k]) for k in KEYS)
    if not all(np.issubdtype(a.dtype, np.integer) for a in (obs, action, place, lengths, event)):
        return "its arrays must hold integers"
    n, t = action.shape if action.ndim == 2 else (None, None)
    if n is None or obs.shape != (n, t, width) or place.shape != (n, t, 2) or lengths.shape != (n,):
        return (
            f"its arrays have shapes obs {obs.shape}, action {action.shape}, place {place.shape}, lengths "
            f"{lengths.shape}; allowed: obs [N, T, {width}], action [N, T], place [N, T, 2], lengths [N]"
        )
    if event.shape != (n, t):
        return f"its event array has shape {event.shape}; it must be [N, T] = {(n, t)}"
    if n and (lengths.min() < 1 or lengths.max() > t):
        return f"its episode lengths span {lengths.min()}..{lengths.max()}; they must be in [1, {t}]"
    real = np.arange(t)[None, :] < lengths[:, None]
    # A permute task's empty slots hold -1 in their cells, and its held column a slot or -1.
    lowest_cell, held_range = (0, (0, 1)) if layout.swap else (-1, (-1, layout.slots - 1))
    checks = [
        ("action labels on real steps", action[real], 0, num_actions(layout.slots) - 1),
        ("action labels on padding", action[~real], -1, -1),
        ("place labels on Place steps", place[real & (action == PLACE)], 0, grid_size - 1),
        ("place labels off Place steps", place[~(real & (action == PLACE))], -1, -1),
        ("cube and TEMP cells in the observations", obs[real][:, layout.cell_columns()], lowest_cell, grid_size - 1),
        (
            "gripper flags in the observations" if layout.swap else "held cubes in the observations",
            obs[real][:, layout.held_column],
            *held_range,
        ),  # fmt: skip
        ("events", event[real], min(Event), max(Event)),
    ]
    for what, values, lo, hi in checks:
        if values.size and (values.min() < lo or values.max() > hi):
            bad = values[(values < lo) | (values > hi)].ravel()[0]
            return f"its {what} include {int(bad)}; they must be in [{lo}, {hi}]"
    return None
