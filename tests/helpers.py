"""Fault injection for the reliability tests, switched on by environment variables so that the runs being
compared keep one config (and so one run key): ``+callbacks.fault._target_=tests.helpers.FaultInjection``."""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path

import lightning as L
import pytest

STALL_TEST = "SWAP_TEST_STALL_IN_TEST"  # a marker path: written when the test phase starts, then it sleeps
EPOCH_SLEEP = "SWAP_TEST_EPOCH_SLEEP"  # seconds to sleep at the end of every training epoch
FAULT = "+callbacks.fault._target_=tests.helpers.FaultInjection"  # the override that installs it


class FaultInjection(L.Callback):
    def on_test_start(self, trainer, pl_module):
        marker = os.environ.get(STALL_TEST)
        if marker:
            Path(marker).write_text("testing")
            time.sleep(120)

    def on_train_epoch_end(self, trainer, pl_module):
        time.sleep(float(os.environ.get(EPOCH_SLEEP, "0")))


def wait_until(done, proc, what: str, timeout: float = 300, detail=lambda: "") -> None:
    """Poll ``done()`` until it is true; fail if ``proc`` ends first or ``timeout`` seconds pass."""
    deadline = time.monotonic() + timeout
    while not done():
        assert proc.poll() is None, f"the process ended before {what}: {detail()}"
        assert time.monotonic() < deadline, f"no {what} within {timeout} s: {detail()}"
        time.sleep(0.05)


# The tests of "every core this process may use": Linux keeps a CPU affinity mask, macOS and Windows none.
needs_affinity = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="this OS keeps no CPU affinity")


@contextlib.contextmanager
def one_core():
    """The calling thread narrowed to one of its cores, as a job given one CPU of a bigger node is, then put back;
    yields the mask it had."""
    mask = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(mask)})
    try:
        yield mask
    finally:
        os.sched_setaffinity(0, mask)
