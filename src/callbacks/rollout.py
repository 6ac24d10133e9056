"""Closed-loop grid rollouts each epoch, for checkpoint selection on closed-loop success."""

from __future__ import annotations

import copy

import lightning as L

from src.data.encoding import encoder_from_config
from src.envs.grid import GridWorld
from src.evaluation.episodes import evaluate_batch, evaluate_policy
from src.policies.lstm import BatchPlanner, Planner
from src.task.spec import as_spec
from src.task.world import failure_model


class GridRollout(L.Callback):
    """Every ``every_n_epochs`` epochs, run ``episodes`` seeded grid episodes with the current net.

    Logs ``rollout/success_rate`` and ``rollout/mean_steps`` (before ModelCheckpoint reads them, so
    ``callbacks.model_checkpoint.monitor=rollout/success_rate`` selects on closed-loop success).
    The episodes are the same every time (``seed``), so epochs are compared on equal terms.

    ``failures``: the widened model's settings (`world.WIDE_FIELDS`), as the training data's by default; ``task``:
    the training data's task (None: the swap).

    ``batched=True`` steps all episodes as one batch (`evaluate_batch`: the same distribution, other
    episodes than one at a time for a seed), about 50x faster, so thousands of episodes cost a fraction
    of a second per epoch (docs/benchmarks.md, "grid").
    """

    def __init__(
        self,
        episodes: int = 200,
        every_n_epochs: int = 1,
        failure_p: float = 0.2,
        disturb_p: float = 0.0,
        max_steps: int = 100,
        seed: int = 12345,
        batched: bool = False,
        failures: dict | None = None,
        task=None,
    ):
        self.task = as_spec(task)
        self.episodes, self.every = episodes, every_n_epochs
        self.failures = failure_model(failure_p, disturb_p=disturb_p, **(failures or {}))
        self.max_steps, self.seed, self.batched = max_steps, seed, batched

    def on_validation_epoch_end(self, trainer, pl_module):
        if trainer.sanity_checking or (trainer.current_epoch + 1) % self.every:
            return
        # One process plays the episodes; in multi-process training the others receive its summary.
        summary = self._rollouts(pl_module) if trainer.is_global_zero else None
        if trainer.world_size > 1:
            summary = trainer.strategy.broadcast(summary, src=0)
        sync = trainer.world_size > 1  # the same value everywhere: averaging it changes nothing
        pl_module.log("rollout/success_rate", summary["success_rate"], sync_dist=sync)
        pl_module.log("rollout/mean_steps", summary["steps_mean"], sync_dist=sync)

    def _rollouts(self, pl_module) -> dict:
        encoder = encoder_from_config(pl_module.hparams.encoder_config)
        # A CPU copy in eval mode: the planner reads the weights as they are now, and training goes on
        # with the original.
        planner = Planner(copy.deepcopy(pl_module.net).cpu(), encoder, task=self.task)
        if self.batched:  # on the device the module trains on (the CPU copy above decides one episode at a time)
            batch = BatchPlanner(planner, pl_module.device)
            summary = evaluate_batch(
                batch, self.episodes, self.failures, encoder.grid_size, self.max_steps, self.seed, self.task
            )
        else:
            env = GridWorld(encoder.grid_size, self.failures, task=self.task)
            summary = evaluate_policy(planner, env, self.episodes, self.failures, self.max_steps, self.seed)
        return summary
