"""A training process that another Python process started ends when that process dies, and ends quietly when
one of its peers does."""

from __future__ import annotations

import os
import signal
import sys

import lightning as L

from src.config.parent import end_with_parent


class EndWithParentProcess(L.Callback):
    """`end_with_parent` from the trainer's setup on: in a ``ddp_spawn`` worker, the first point where the
    project's code runs. (A job of ``hydra/launcher=processes`` watches its parent from its first line.)"""

    def setup(self, trainer, pl_module, stage: str) -> None:
        end_with_parent()


class EndQuietlyWhenAPeerIsGone(L.Callback):
    """In a worker of several, a SIGTERM whose handler cannot reach the other workers ends this one with exit 1
    and no traceback.

    When one ``ddp_spawn`` worker dies, torch terminates the others with SIGTERM; Lightning's handler then
    broadcasts to the dead one and raises. Landing while the worker is already reporting its own error, or while
    it runs its exit finalizers, that raise prints a traceback on the user's terminal, though train.py has already
    named the worker that died. A SIGTERM with every worker alive (a user's, a scheduler's) is Lightning's as before.
    Wrapped once the trainer has registered its handlers: from the sanity check or the first epoch on."""

    def _wrap_handler(self, trainer) -> None:
        previous = signal.getsignal(signal.SIGTERM)
        if trainer.world_size < 2 or not callable(previous) or getattr(previous, "peer_aware", False):
            return

        def handler(signum, frame):
            try:
                previous(signum, frame)
            except RuntimeError:  # the broadcast found a peer gone: the parent reports which one
                # Ended here and now: a raise lands wherever the signal did, in torch's error report or in an exit
                # finalizer, and prints a traceback from there. What SIGTERM's default would do, with exit 1.
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(1)

        handler.peer_aware = True
        signal.signal(signal.SIGTERM, handler)

    def on_sanity_check_start(self, trainer, pl_module) -> None:
        self._wrap_handler(trainer)

    def on_train_start(self, trainer, pl_module) -> None:
        self._wrap_handler(trainer)
