"""Where a checkpoint reference points, checked without loading torch or MLflow, so that evaluate.py refuses a
mistyped path before they load: a local file, or a ``runs:/`` or ``models:/`` reference that `resolve_checkpoint`
fetches from MLflow."""

from __future__ import annotations

from pathlib import Path

STORE_SCHEMES = ("runs:/", "models:/")


class CheckpointError(ValueError):
    """A checkpoint that cannot serve as a planner (missing, unreadable, foreign, or mismatching)."""


def local_checkpoint(ref: str | Path) -> Path | None:
    """The file ``ref`` names, or None for a reference into MLflow; `CheckpointError` for a path that is no file."""
    if isinstance(ref, str) and ref.startswith(STORE_SCHEMES):
        return None
    path = Path(ref).expanduser()
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(ref)!r} does not exist or is not a file; pass a .ckpt file")
    return path
