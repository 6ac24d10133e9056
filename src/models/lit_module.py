"""LightningModule that trains a `RecurrentNet` on expert sequences with teacher forcing."""

from __future__ import annotations

from collections.abc import Callable

import lightning as L
import torch
from torch import nn

from src.models.metrics import epoch_metrics, step_stats
from src.models.spec import SPEC_KEY, make_spec

# The test stage runs two dataloaders, in this order (see `ExpertDataModule.test_dataloader`).
TEST_PREFIXES = ("test", "long")
# The checkpoint entry holding a finished training epoch's metrics that had not reached the logger yet.
UNLOGGED_KEY = "unlogged_train_epoch"


class TeacherForcingModule(L.LightningModule):
    """Cross-entropy on the action head over real steps, and on the x/y heads over Place steps
    (cross-entropy for ``arg_head="classification"``, squared error for ``"regression"``).

    loss = action_loss + arg_loss_weight * arg_loss, where arg_loss is the mean of the x and y losses; so
    ``arg_loss_weight=2`` is Keras's equal-weight sum of the three heads' losses (``experiment=paper_keras``).

    Logs per epoch, for prefix in train/val (and test/long in the test stage): loss, action_loss,
    arg_loss, action_acc, arg_acc (per coordinate), place_acc (both), seq_acc (whole sequence).
    The checkpoint carries what `src.policies.lstm.Planner` needs: the encoder and network configs (and the
    training data's failure model, ``failure_config``, and task, ``task_config``, for evaluation).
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
        failure_config: dict | None = None,
        task_config: dict | None = None,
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
        self._counts: dict[str, torch.Tensor] = {}  # per split: the summed counts vector of `step_stats`
        self._unlogged: dict | None = None  # from the checkpoint a run resumes from
        self._train_logged: dict | None = None  # the last training epoch's metrics, as logged

    def forward(self, x, state=None):
        return self.net(x, state)

    def _step(self, batch, prefix: str) -> torch.Tensor:
        action_logits, x_out, y_out, _ = self.net(batch["obs"])
        action_loss, arg_loss, counts = step_stats(
            action_logits, x_out, y_out, batch, self.net.arg_head, self.net.grid_size
        )
        running = self._counts.get(prefix)
        self._counts[prefix] = counts if running is None else running + counts
        return action_loss + self.arg_loss_weight * arg_loss

    def _log_epoch(self, prefix: str) -> None:
        counts = self._counts.pop(prefix, None)
        if counts is None:
            return
        distributed = self.trainer.world_size > 1
        if distributed:  # each process counted its share of the split: the epoch's counts are their sum
            counts = self.all_gather(counts).sum(dim=0)
        metrics = {f"{prefix}/{k}": v for k, v in epoch_metrics(counts, self.arg_loss_weight).items()}
        # Every process holds the same values now; sync_dist averages them (no change) for Lightning's bookkeeping.
        self.log_dict(metrics, prog_bar=False, sync_dist=distributed)
        if prefix == "train":  # as float32, the values Lightning's log passes on
            as_logged = {k: torch.tensor(v, dtype=torch.float32).item() for k, v in metrics.items()}
            self._train_logged = {"epoch": self.current_epoch, "metrics": as_logged}

    def training_step(self, batch, batch_idx):
        return self._step(batch, "train")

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
        run_id = getattr(self.logger, "run_id", None)
        hp = self.hparams
        checkpoint[SPEC_KEY] = make_spec(
            hp.encoder_config, hp.net_config, run_id, hp.get("failure_config"), hp.get("task_config")
        )
        # Lightning's checkpoint callbacks save after on_train_epoch_end has logged the epoch but before the logger
        # has received it: a run killed in between would resume after an epoch whose train/* metrics it lacks. They
        # ride in the checkpoint and are logged on resume.
        if self._train_logged is not None and self._train_logged["epoch"] == self.current_epoch:
            checkpoint[UNLOGGED_KEY] = self._train_logged

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        self._unlogged = checkpoint.get(UNLOGGED_KEY)

    def on_train_start(self):
        # The resumed epoch's train/* metrics, if the interrupted process saved them but did not log them; the epoch
        # logger skips what the run already has, so a run killed after logging them gains nothing twice.
        if self._unlogged is not None and self.logger is not None:
            epoch = self._unlogged["epoch"]
            self.logger.log_metrics({**self._unlogged["metrics"], "epoch": epoch}, step=epoch)
        self._unlogged = None
