"""A training process that another Python process started ends when that process dies."""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import signal
import threading

import lightning as L


class EndWithParentProcess(L.Callback):
    """In a process started through ``multiprocessing`` (a ``ddp_spawn`` worker; a job of
    ``hydra/launcher=processes``), a thread waits on the parent process and, once it is gone, kills this one as
    the parent was killed: otherwise a ``kill -9`` of ``train.py`` or of the sweep leaves its workers training on,
    unseen, and racing the ``resume=true`` that continues the run. A process started any other way has no such
    parent, and nothing is watched."""

    def __init__(self):
        self._watching = False

    def setup(self, trainer, pl_module, stage: str) -> None:
        parent = multiprocessing.parent_process()
        if parent is None or self._watching:
            return
        self._watching = True
        threading.Thread(target=_end_with, args=(parent.sentinel,), name="end-with-parent", daemon=True).start()


def _end_with(sentinel: int) -> None:
    multiprocessing.connection.wait([sentinel])
    os.kill(os.getpid(), signal.SIGKILL)
