"""LightningModule that trains a `RecurrentNet` on expert sequences with teacher forcing."""

from __future__ import annotations

from collections.abc import Callable

import lightning as L
import torch
from lightning.pytorch.plugins.precision import Precision
from lightning.pytorch.profilers import PassThroughProfiler
from lightning.pytorch.strategies import SingleDeviceStrategy
from torch import nn

from src.models.fused import fused_loss, head_loss_weights
from src.models.metrics import EpochCounts, epoch_metrics, step_stats

# The test stage runs two dataloaders, in this order (see `SwapDataModule.test_dataloader`).
TEST_PREFIXES = ("test", "long")
CHECKPOINT_FORMAT = 1
# The checkpoint entry that rebuilds the policy (`src.policies.checkpoint`); "planner" in older checkpoints.
SPEC_KEY = "policy_spec"


# The hooks Lightning's manual optimization calls around each backward pass and optimizer step.
STEP_HOOKS = ("on_before_backward", "on_after_backward", "on_before_optimizer_step")


def _nothing_listens_to_step_hooks(module: L.LightningModule) -> bool:
    """True when Lightning's zero_grad / manual_backward / step would only run torch's calls: one device, 32-bit
    precision, no profiler, and no callback or module method on `STEP_HOOKS` or ``backward``."""
    trainer = module.trainer
    if (type(trainer.strategy) is not SingleDeviceStrategy or type(trainer.strategy.precision_plugin) is not Precision
            or type(trainer.profiler) is not PassThroughProfiler):  # fmt: skip
        return False
    callback_listens = any(getattr(type(cb), h) is not getattr(L.Callback, h) for cb in trainer.callbacks
                           for h in STEP_HOOKS)  # fmt: skip
    module_listens = any(
        getattr(type(module), h) is not getattr(L.LightningModule, h) for h in (*STEP_HOOKS, "backward")
    )
    return not callback_listens and not module_listens


class TeacherForcingModule(L.LightningModule):
    """Cross-entropy on the action head over real steps, and on the x/y heads over Place steps
    (cross-entropy for ``arg_head="classification"``, squared error for ``"regression"``).

    loss = action_loss + arg_loss_weight * arg_loss, where arg_loss is the mean of the x and y losses; so
    ``arg_loss_weight=2`` is Keras's equal-weight sum of the three heads' losses (``experiment=paper_keras``).

    Logs per epoch, for prefix in train/val (and test/long in the test stage): loss, action_loss,
    arg_loss, action_acc, arg_acc (per coordinate), place_acc (both), seq_acc (whole sequence).
    The checkpoint carries what `src.policies.lstm.Planner` needs: the encoder and network configs.

    ``fused_loss=True`` computes the heads, losses and counts as one autograd op (`src.models.fused`), to float
    rounding what the reference path (`RecurrentNet`'s heads, then `step_stats`) gives, in fewer ops.

    ``steps_per_batch`` > 1 (with ``data.steps_per_batch``, which groups the minibatches) takes that many
    optimizer steps in one Lightning training step, through Lightning's manual optimization: zero_grad,
    backward and step per minibatch, as the automatic loop orders them, so the weights are bit for bit those
    of ``steps_per_batch=1`` (tests/test_training_step.py), while Lightning's per-step hooks run once per group
    (their cost per step: docs/performance.md). When no callback or module method listens to the backward and
    optimizer-step hooks, the minibatch steps call torch directly and count Lightning's optimizer steps
    themselves. The learning-rate scheduler steps per epoch either way.
    """

    def __init__(
        self,
        net: nn.Module,
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable | None = None,
        arg_loss_weight: float = 1.0,
        arg_head: str = "classification",
        encoder_config: dict | None = None,
        net_config: dict | None = None,
        steps_per_batch: int = 1,
        fused_loss: bool = False,
    ):
        super().__init__()
        self.save_hyperparameters(ignore=["net", "optimizer", "scheduler"], logger=False)
        self.net = net
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.arg_loss_weight = arg_loss_weight
        # The network's own head decides the loss; ``arg_head`` is the config's record of it, which the
        # start-up checks keep equal to model.net.arg_head.
        if net.arg_head != arg_head:
            raise ValueError(f"model.arg_head={arg_head!r} but the network was built with {net.arg_head!r}")
        self._counts: dict[str, EpochCounts] = {}  # per split
        self.fused_loss = fused_loss
        # Not in the state dict, so checkpoints are the same with either path.
        self.register_buffer("head_loss_weights", head_loss_weights(arg_loss_weight), persistent=False)
        self.automatic_optimization = steps_per_batch == 1
        self._direct_steps = False  # set by on_train_start

    @property
    def arg_loss_weight(self) -> float:
        return self._arg_loss_weight

    @arg_loss_weight.setter
    def arg_loss_weight(self, weight: float) -> None:
        # A callback may anneal the weight: the fused loss's per-head weights follow it.
        self._arg_loss_weight = weight
        if "head_loss_weights" in self._buffers:
            self.head_loss_weights.copy_(head_loss_weights(weight))

    def forward(self, x, state=None):
        return self.net(x, state)

    def _step(self, batch, prefix: str) -> torch.Tensor:
        counts = self._counts.get(prefix) or self._counts.setdefault(prefix, EpochCounts())
        if self.fused_loss:
            return fused_loss(self.net, batch, self.head_loss_weights, counts)
        action_logits, x_out, y_out, _ = self.net(batch["obs"])
        action_loss, arg_loss, step_counts = step_stats(
            action_logits, x_out, y_out, batch, self.net.arg_head, self.net.grid_size
        )
        counts.add_vector(step_counts)
        return action_loss + self.arg_loss_weight * arg_loss

    def _log_epoch(self, prefix: str) -> None:
        counts = self._counts.pop(prefix, None)
        if counts is None:
            return
        metrics = epoch_metrics(counts.total(), self.arg_loss_weight)
        self.log_dict({f"{prefix}/{k}": v for k, v in metrics.items()}, prog_bar=False)

    def training_step(self, batch, batch_idx):
        if self.automatic_optimization:
            return self._step(batch, "train")
        optimizer = self.optimizers()
        minibatches = batch if isinstance(batch, list) else [batch]  # a loader that does not group: one
        if self._direct_steps:
            # What Lightning's calls below do when nothing listens to their hooks, without the hook dispatch
            # (~0.1 ms per minibatch at batch 4: docs/performance.md); the same progress counts, so global_step.
            raw, progress = (
                optimizer.optimizer,
                self.trainer.fit_loop.epoch_loop.manual_optimization.optim_step_progress,
            )
            for minibatch in minibatches:
                loss = self._step(minibatch, "train")
                raw.zero_grad()
                loss.backward()
                progress.increment_ready()
                raw.step()
                progress.increment_completed()
            return loss
        for minibatch in minibatches:
            loss = self._step(minibatch, "train")
            optimizer.zero_grad()
            self.manual_backward(loss)
            optimizer.step()
        return loss

    def on_train_start(self):
        self._direct_steps = not self.automatic_optimization and _nothing_listens_to_step_hooks(self)

    def on_train_epoch_start(self):
        # Manual optimization steps the scheduler itself: to the epoch about to run, which also puts right a
        # scheduler restored from a checkpoint saved at the end of the previous epoch, before its step.
        scheduler = None if self.automatic_optimization else self.lr_schedulers()
        while scheduler is not None and scheduler.last_epoch < self.current_epoch:
            scheduler.step()

    def on_train_epoch_end(self):
        self._log_epoch("train")

    def validation_step(self, batch, batch_idx):
        self._step(batch, "val")

    def on_validation_epoch_end(self):
        if self.trainer.sanity_checking:
            self._counts.pop("val", None)
            return
        self._log_epoch("val")

    def test_step(self, batch, batch_idx, dataloader_idx: int = 0):
        self._step(batch, TEST_PREFIXES[dataloader_idx])

    def on_test_epoch_end(self):
        for prefix in TEST_PREFIXES:
            self._log_epoch(prefix)

    def configure_optimizers(self):
        optimizer = self.optimizer_factory(params=self.parameters())
        if self.scheduler_factory is None:
            return optimizer
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": self.scheduler_factory(optimizer=optimizer)}}

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint[SPEC_KEY] = {
            "format": CHECKPOINT_FORMAT,
            "encoder": self.hparams.encoder_config,
            "net": self.hparams.net_config,
            # Lets evaluate.py link its runs to the training run.
            "mlflow_run_id": getattr(self.logger, "run_id", None),
        }
