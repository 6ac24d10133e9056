"""The callback a test's training run carries to stall where the test kills it (`tests.helpers.FAULT`), in a module
of its own: the helpers' other users (a subprocess's script among them) need not import Lightning."""

from __future__ import annotations

import os
import time
from pathlib import Path

import lightning as L

from tests.helpers import EPOCH_SLEEP, STALL_TEST


class FaultInjection(L.Callback):
    def on_test_start(self, trainer, pl_module):
        marker = os.environ.get(STALL_TEST)
        if marker:
            Path(marker).write_text("testing")
            time.sleep(120)

    def on_train_epoch_end(self, trainer, pl_module):
        time.sleep(float(os.environ.get(EPOCH_SLEEP, "0")))
