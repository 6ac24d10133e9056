"""Training step cost: Lightning beside a plain PyTorch loop and the nn.LSTM kernel alone, on the paper recipe."""

from __future__ import annotations

import copy
import statistics
import time

import torch

from bench.common import Recorder, compose
from src.config.cores import usable_cores
from src.models.metrics import step_stats
from src.training.builder import build

GROUPS = ("train",)


def run(record: Recorder, epochs: int = 3, rounds: int = 3) -> None:
    """Lightning and a plain PyTorch loop on the same data, network, optimizer and thread count.

    The two alternate for ``rounds`` rounds of ``epochs`` epochs each (the first epoch of each round
    is a warm-up and is dropped), so that a slow spell of a shared machine hits both alike.
    """
    import lightning as L

    cfg = compose(["experiment=paper"])  # the paper's data, network and optimizer; the Trainer is built here
    threads = cfg.threads or usable_cores()
    torch.set_num_threads(threads)
    _, dm, template = build(cfg)
    dm.setup()
    steps_per_epoch = len(dm.train_dataloader())

    def step_loss(net, batch):
        action_loss, arg_loss, _ = step_stats(*net(batch["obs"])[:3], batch, net.arg_head, net.grid_size)
        return action_loss + template.arg_loss_weight * arg_loss

    def plain_step(net, opt, batch) -> None:
        loss = step_loss(net, batch)
        opt.zero_grad()
        loss.backward()
        opt.step()

    def plain_epochs() -> list[float]:
        net = copy.deepcopy(template.net)
        opt = template.optimizer_factory(params=net.parameters())
        times = []
        for _ in range(epochs):
            t0 = time.perf_counter()
            net.train()
            for batch in dm.train_dataloader():
                plain_step(net, opt, batch)
            net.eval()
            with torch.inference_mode():
                for batch in dm.val_dataloader():
                    step_loss(net, batch)
            times.append(time.perf_counter() - t0)
        return times[1:]

    def lstm_kernel_epochs() -> list[float]:
        """Only the recurrent core's forward and backward on the same batches: the floor of a step."""
        net = copy.deepcopy(template.net)
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            for batch in dm.train_dataloader():
                h, _ = net.rnn(batch["obs"])
                h.sum().backward()
            times.append(time.perf_counter() - t0)
        return times[1:]

    def piece_epochs() -> dict[str, float]:
        """The plain step built up piece by piece (one epoch each, no validation): where its time goes."""
        net = copy.deepcopy(template.net)
        opt = template.optimizer_factory(params=net.parameters())
        batches = list(dm.train_dataloader())

        def heads(batch):
            a, x, y, _ = net(batch["obs"])
            (a.sum() + x.sum() + y.sum()).backward()

        out = {}
        for name, fn in (
            ("+ heads", heads),
            ("+ losses and counts", lambda b: step_loss(net, b).backward()),
            ("+ zero_grad and Adam", lambda b: plain_step(net, opt, b)),
        ):
            t0 = time.perf_counter()
            for batch in batches:
                fn(batch)
            out[name] = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in dm.train_dataloader():
            pass
        out["batch assembly alone"] = time.perf_counter() - t0
        return out

    lightning, plain, kernel, pieces = [], [], [], []
    for _ in range(rounds):
        L.seed_everything(0, verbose=False)
        lightning += lightning_epoch_times(template, dm, epochs)[1:]
        plain += plain_epochs()
        kernel += lstm_kernel_epochs()
        pieces.append(piece_epochs())
    adam_step_rows(record, template.net)
    lightning_epoch, plain_epoch = statistics.median(lightning), statistics.median(plain)
    note = f"median of {len(lightning)} epochs; {threads} thread(s)"
    record(
        "train",
        "paper recipe: seconds per epoch (Lightning, incl. validation)",
        f"{lightning_epoch:.2f} s",
        f"{note}; automatic optimization, as train.py runs it",
    )
    record(
        "train",
        "paper recipe: optimizer steps per second at batch 4",
        f"{steps_per_epoch / lightning_epoch:.0f}/s",
        f"{steps_per_epoch} steps/epoch",
    )
    record(
        "train",
        "paper recipe: 150 epochs, extrapolated from the epoch median",
        f"{150 * lightning_epoch / 60:.1f} min",
        "without per-epoch checkpointing and MLflow logging",
    )
    record("train", "plain PyTorch loop: seconds per epoch (same data, incl. validation)", f"{plain_epoch:.2f} s", note)
    record("train", "Lightning overhead (Lightning / plain loop)", f"{lightning_epoch / plain_epoch:.2f}x", "")
    kernel_epoch = statistics.median(kernel)
    kernel_step = kernel_epoch / steps_per_epoch
    record(
        "train",
        "paper recipe epoch (Lightning, incl. validation) / nn.LSTM forward + backward alone",
        f"{lightning_epoch / kernel_epoch:.2f}x",
        f"{lightning_epoch:.2f} s / {kernel_epoch:.2f} s for the same {steps_per_epoch} batches; aim <= 1.5x",
    )
    for name in pieces[0]:
        ms = 1e3 * statistics.median(p[name] for p in pieces) / steps_per_epoch
        note = "cumulative: each row adds its piece to the row above" if name == "+ heads" else ""
        record(
            "train", f"per step: nn.LSTM {name}" if name.startswith("+") else f"per step: {name}", f"{ms:.2f} ms", note
        )
    record(
        "train",
        "nn.LSTM forward + backward alone, per step (the bound)",
        f"{1e3 * kernel_step:.2f} ms",
        f"{kernel_step * steps_per_epoch / plain_epoch:.0%} of a plain-loop epoch; "
        f"150 epochs of it alone: {150 * kernel_step * steps_per_epoch / 60:.1f} min",
    )


def adam_step_rows(record: Recorder, net: torch.nn.Module, calls: int = 3000) -> None:
    """One optimizer step on the paper network's parameters (gradients set), for each of torch.optim.Adam's
    public implementations: the single fused kernel (conf/model/lstm3.yaml's choice), foreach, and the for-loop."""
    net = copy.deepcopy(net)
    for p in net.parameters():
        p.grad = torch.randn_like(p)
    for name, kwargs in (
        ("fused=True", {"fused": True}),
        ("foreach=True", {"foreach": True}),
        ("foreach=False", {"foreach": False}),
    ):
        opt = torch.optim.Adam(net.parameters(), **kwargs)
        opt.step()  # creates the state
        samples = []
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(calls):
                opt.step()
            samples.append((time.perf_counter() - t0) / calls)
        record(
            "train",
            f"one optimizer step, torch.optim.Adam({name})",
            f"{1e6 * min(samples):.0f} us",
            "the paper network's 18 tensors; best of 3",
        )


def lightning_epoch_times(template, dm, epochs: int) -> list[float]:
    """Seconds per training epoch (Lightning's validation pass included) of ``epochs`` epochs of a copy of the built
    module on ``dm``, with no logger or checkpoints: the training step's own cost."""
    import lightning as L

    class EpochTimer(L.Callback):
        def __init__(self):
            self.times, self._t = [], 0.0

        def on_train_epoch_start(self, trainer, module):
            self._t = time.perf_counter()

        def on_train_epoch_end(self, trainer, module):
            self.times.append(time.perf_counter() - self._t)

    timer = EpochTimer()
    trainer = L.Trainer(
        accelerator="cpu",
        max_epochs=epochs,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        deterministic=True,
        callbacks=[timer],
    )
    trainer.fit(copy.deepcopy(template), datamodule=dm)
    # Train epoch time includes the validation pass that Lightning runs inside it.
    return timer.times
