"""Range checks of a split's arrays, where they enter training: a cache file read back, or a generator's output.

A cache whose checksum was recomputed after its labels were edited passes the checksum, so its values are checked
too: a label outside its head's range would train on garbage (or index past a buffer) instead of failing.
"""

from __future__ import annotations

import numpy as np

from src.task.events import Event
from src.task.world import NUM_ACTIONS, OBS_DIM, PLACE

KEYS = ("obs", "action", "place", "lengths", "event")


def split_problem(arrays: dict[str, np.ndarray], grid_size: int) -> str | None:
    """What is wrong with a padded split (`src.data.generator.pad_episodes`' layout), in one line, or None."""
    missing = [k for k in KEYS if k not in arrays]
    if missing:
        return f"it has no {missing} arrays; a split holds {list(KEYS)}"
    obs, action, place, lengths, event = (np.asarray(arrays[k]) for k in KEYS)
    if not all(np.issubdtype(a.dtype, np.integer) for a in (obs, action, place, lengths, event)):
        return "its arrays must hold integers"
    n, t = action.shape if action.ndim == 2 else (None, None)
    if n is None or obs.shape != (n, t, OBS_DIM) or place.shape != (n, t, 2) or lengths.shape != (n,):
        return (
            f"its arrays have shapes obs {obs.shape}, action {action.shape}, place {place.shape}, lengths "
            f"{lengths.shape}; allowed: obs [N, T, {OBS_DIM}], action [N, T], place [N, T, 2], lengths [N]"
        )
    if event.shape != (n, t):
        return f"its event array has shape {event.shape}; it must be [N, T] = {(n, t)}"
    if n and (lengths.min() < 1 or lengths.max() > t):
        return f"its episode lengths span {lengths.min()}..{lengths.max()}; they must be in [1, {t}]"
    real = np.arange(t)[None, :] < lengths[:, None]
    checks = [
        ("action labels on real steps", action[real], 0, NUM_ACTIONS - 1),
        ("action labels on padding", action[~real], -1, -1),
        ("place labels on Place steps", place[real & (action == PLACE)], 0, grid_size - 1),
        ("place labels off Place steps", place[~(real & (action == PLACE))], -1, -1),
        ("cube and TEMP cells in the observations", obs[real][:, [0, 1, 2, 3, 5, 6]], 0, grid_size - 1),
        ("gripper flags in the observations", obs[real][:, 4], 0, 1),
        ("events", event[real], min(Event), max(Event)),
    ]
    for what, values, lo, hi in checks:
        if values.size and (values.min() < lo or values.max() > hi):
            bad = values[(values < lo) | (values > hi)].ravel()[0]
            return f"its {what} include {int(bad)}; they must be in [{lo}, {hi}]"
    return None
