"""An MLFlowLogger whose metric steps are epochs and which never logs an epoch twice."""

from __future__ import annotations

import sys

from lightning.pytorch.loggers import MLFlowLogger
from lightning.pytorch.utilities import rank_zero_only
from lightning.pytorch.utilities.exceptions import SIGTERMException

from src.tracking.store import server_gone


class EpochMLFlowLogger(MLFlowLogger):
    """Epoch-stepped metrics; on a resumed run (``run_id`` given), steps already logged are skipped.

    A run killed between logging an epoch and checkpointing it replays that epoch on resume; the
    replay is identical (seeded batches), so skipping it keeps each epoch in the run exactly once.
    Interruptions (Ctrl-C, SIGTERM) finish the run as KILLED rather than FAILED; a successful fit leaves the
    run RUNNING for its owner to close.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.tracking_uri = kwargs.get("tracking_uri")
        self._resumed = kwargs.get("run_id") is not None
        self._logged_steps: dict[str, int] | None = None

    def _existing_steps(self) -> dict[str, int]:
        client, run_id = self.experiment, self.run_id
        keys = client.get_run(run_id).data.metrics
        return {k: max(m.step for m in client.get_metric_history(run_id, k)) for k in keys}

    @rank_zero_only  # as the base class's: in multi-process training only the first process logs
    def log_metrics(self, metrics, step=None):
        if "epoch" in metrics:
            step = int(metrics["epoch"])
        if self._resumed and step is not None:
            if self._logged_steps is None:
                self._logged_steps = self._existing_steps()
            metrics = {k: v for k, v in metrics.items() if self._logged_steps.get(k, -1) < step}
            if not metrics:
                return
        super().log_metrics(metrics, step)

    def finalize(self, status: str = "success") -> None:
        # Lightning finalizes at the end of fit and of test; the run is not finished then, since what it
        # promises (test metrics, the best checkpoint) comes after: train.py closes it FINISHED itself.
        if status in ("success", "finished"):
            return
        # A server that is gone would make the closing request wait out its retries too (about 8 s): the run is
        # left RUNNING to be resumed, as train.py leaves it (`server_gone`).
        failure = sys.exc_info()[1]
        if failure is not None and server_gone(failure, self.tracking_uri):
            return
        # Lightning reports interruptions as "failed"; the exception being handled tells them apart.
        if status == "failed" and isinstance(failure, KeyboardInterrupt | SIGTERMException):
            status = "KILLED"
        super().finalize(status)
