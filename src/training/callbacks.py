"""Lightning callbacks of a training run: closed-loop rollouts for checkpoint selection, and wall-clock timing."""

from __future__ import annotations

import copy
import time

import lightning as L

from src.data.encoding import encoder_from_config
from src.envs.grid import GridWorld
from src.evaluation.evaluate import evaluate_batch, evaluate_policy
from src.policies.lstm import BatchPlanner, Planner
from src.task.world import FailureModel


class GridRollout(L.Callback):
    """Every ``every_n_epochs`` epochs, run ``episodes`` seeded grid episodes with the current net.

    Logs ``rollout/success_rate`` and ``rollout/mean_steps`` (before ModelCheckpoint reads them, so
    ``callbacks.model_checkpoint.monitor=rollout/success_rate`` selects on closed-loop success).
    The episodes are the same every time (``seed``), so epochs are compared on equal terms.

    ``batched=True`` steps all episodes as one batch (`evaluate_batch`: the same distribution, other
    episodes than one at a time for a seed), about 50x faster, so thousands of episodes cost a fraction
    of a second per epoch (docs/benchmarks.md, "grid").
    """

    def __init__(self, episodes: int = 200, every_n_epochs: int = 1, failure_p: float = 0.2,
                 disturb_p: float = 0.0, max_steps: int = 100, seed: int = 12345,
                 batched: bool = False):  # fmt: skip
        self.episodes, self.every = episodes, every_n_epochs
        self.failures = FailureModel(failure_p, failure_p, disturb_p)
        self.max_steps, self.seed, self.batched = max_steps, seed, batched

    def on_validation_epoch_end(self, trainer, pl_module):
        if trainer.sanity_checking or (trainer.current_epoch + 1) % self.every:
            return
        encoder = encoder_from_config(pl_module.hparams.encoder_config)
        # A CPU copy in eval mode: the planner reads the weights as they are now, and training goes on
        # with the original.
        planner = Planner(copy.deepcopy(pl_module.net).cpu(), encoder)
        if self.batched:
            summary = evaluate_batch(BatchPlanner(planner), self.episodes, self.failures, encoder.grid_size,
                                     self.max_steps, self.seed)  # fmt: skip
        else:
            env = GridWorld(encoder.grid_size, self.failures)
            summary = evaluate_policy(planner, env, self.episodes, self.failures, self.max_steps, self.seed)
        pl_module.log("rollout/success_rate", summary["success_rate"])
        pl_module.log("rollout/mean_steps", summary["steps_mean"])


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
        pl_module.log("time/epoch_seconds", now - self._epoch_start)
        value = trainer.callback_metrics.get(self.monitor)
        if self.reached_at is None and value is not None and float(value) >= self.target:
            self.reached_at = now - self._fit_start
            pl_module.log("time/to_target_seconds", self.reached_at)
            pl_module.log("time/to_target_epoch", float(trainer.current_epoch))

    def state_dict(self):
        return {"reached_at": self.reached_at, "elapsed": time.perf_counter() - self._fit_start}

    def load_state_dict(self, state_dict):
        self.reached_at = state_dict.get("reached_at")
        self._before = float(state_dict.get("elapsed", 0.0))
        self._fit_start = time.perf_counter() - self._before  # whichever of this and on_fit_start comes first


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

    def state_dict(self):
        return {"seconds": self.seconds}

    def load_state_dict(self, state_dict):
        self._before = float(state_dict.get("seconds", 0.0))
