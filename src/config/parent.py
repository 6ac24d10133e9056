"""A process that another Python process started through ``multiprocessing`` ends when that process dies."""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import signal
import threading

_watching = False


def end_with_parent() -> bool:
    """In a process started through ``multiprocessing`` (a job of ``hydra/launcher=processes``, a ``ddp_spawn``
    worker), a thread waits on the parent process and, once it is gone, kills this one as the parent was killed:
    otherwise a ``kill -9`` of the sweep or of ``train.py`` leaves it running on, unseen, opening MLflow runs and
    racing the ``resume=true`` that continues them. Returns whether a parent is watched (once per process)."""
    global _watching
    parent = multiprocessing.parent_process()
    if parent is None:
        return False
    if not _watching:
        _watching = True
        threading.Thread(target=_end_with, args=(parent.sentinel,), name="end-with-parent", daemon=True).start()
    return True


def _end_with(sentinel: int) -> None:
    multiprocessing.connection.wait([sentinel])
    os.kill(os.getpid(), signal.SIGKILL)
