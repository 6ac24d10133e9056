"""Wall-clock timing of a training run: per epoch, to a target metric, and fit seconds across resumes."""

from __future__ import annotations

import time

import lightning as L
import torch


class TimeToTarget(L.Callback):
    """Logs ``time/epoch_seconds`` each epoch and ``time/to_target_seconds`` once ``monitor`` >= ``target``.

    Wall time counts from the start of fitting (data already generated), validation included, and across
    resumes: the fit seconds spent before an interruption ride in the checkpoint.
    """

    def __init__(self, monitor: str = "val/action_acc", target: float = 0.973):
        self.monitor, self.target = monitor, target
        self.reached_at: float | None = None
        self._fit_start = self._epoch_start = 0.0
        self._before = 0.0

    def on_fit_start(self, trainer, pl_module):
        self._fit_start = time.perf_counter() - self._before

    def on_train_epoch_start(self, trainer, pl_module):
        self._epoch_start = time.perf_counter()

    def on_validation_epoch_end(self, trainer, pl_module):
        if trainer.sanity_checking:
            return
        now = time.perf_counter()
        pl_module.log("time/epoch_seconds", now - self._epoch_start, sync_dist=trainer.world_size > 1)
        value = trainer.callback_metrics.get(self.monitor)
        if self.reached_at is None and value is not None and float(value) >= self.target:
            self.reached_at = now - self._fit_start
            sync = trainer.world_size > 1
            pl_module.log("time/to_target_seconds", self.reached_at, sync_dist=sync)
            pl_module.log("time/to_target_epoch", float(trainer.current_epoch), sync_dist=sync)

    def state_dict(self):
        return {"reached_at": self.reached_at, "elapsed": time.perf_counter() - self._fit_start}

    def load_state_dict(self, state_dict):
        self.reached_at = state_dict.get("reached_at")
        self._before = float(state_dict.get("elapsed", 0.0))
        self._fit_start = time.perf_counter() - self._before  # whichever of this and on_fit_start comes first


FIT_SECONDS = "time/fit_seconds"


class FitTimer(L.Callback):
    """Wall seconds spent fitting, over every process of a run: the elapsed time rides in each checkpoint, so a
    resumed run's ``time/fit_seconds`` counts the interrupted processes' share too (up to their last save)."""

    def __init__(self):
        self._before, self._start = 0.0, None

    @property
    def seconds(self) -> float:
        return self._before + (time.perf_counter() - self._start if self._start is not None else 0.0)

    def on_fit_start(self, trainer, pl_module):
        self._start = time.perf_counter()

    def on_fit_end(self, trainer, pl_module):
        self._before, self._start = self.seconds, None
        if trainer.world_size > 1:  # fitted in spawned workers: callback metrics are what reaches the launcher
            trainer.callback_metrics[FIT_SECONDS] = torch.tensor(self._before)

    def state_dict(self):
        return {"seconds": self.seconds}

    def load_state_dict(self, state_dict):
        self._before = float(state_dict.get("seconds", 0.0))
