"""Training step cost: Lightning beside a plain PyTorch loop and the nn.LSTM kernel alone, on the paper recipe."""

from __future__ import annotations

import os
import statistics
import time

import torch

from bench.common import Recorder, build, compose

GROUPS = ("train",)


def run(record: Recorder, epochs: int = 3, rounds: int = 3) -> None:
    """Lightning and a plain PyTorch loop on the same data, network, optimizer and thread count.

    The two alternate for ``rounds`` rounds of ``epochs`` epochs each (the first epoch of each round
    is a warm-up and is dropped), so that a slow spell of a shared machine hits both alike.
    """
    import hydra
    import lightning as L

    from src.models.fused import fused_loss, head_loss_weights
    from src.models.metrics import EpochCounts, step_stats

    cfg = compose(["experiment=paper"])  # the paper's data, network and optimizer; the Trainer is built here
    threads = cfg.threads or os.cpu_count()
    torch.set_num_threads(threads)
    dm, _, enc = build(cfg)
    steps_per_epoch = len(dm.train_minibatches())
    make_optimizer = hydra.utils.instantiate(cfg.model.optimizer)

    fused = cfg.model.fused_loss
    loss_weights = head_loss_weights(cfg.model.arg_loss_weight)

    def lightning_epochs(steps_per_batch: int, fused_loss: bool = fused) -> list[float]:
        dm.steps_per_batch = steps_per_batch
        return lightning_epoch_times(cfg, dm, enc, epochs, fused_loss)[1:]

    def reference_loss(net, batch):
        al, gl, _ = step_stats(*net(batch["obs"])[:3], batch)
        return al + gl

    def fused_step_loss(net, batch):
        return fused_loss(net, batch, loss_weights, EpochCounts())

    step_loss = fused_step_loss if fused else reference_loss

    def plain_step(net, opt, batch, loss_fn=step_loss) -> None:
        loss = loss_fn(net, batch)
        opt.zero_grad()
        loss.backward()
        opt.step()

    def plain_epochs() -> list[float]:
        _, net, _ = build(cfg)
        opt = make_optimizer(params=net.parameters())
        times = []
        for _ in range(epochs):
            t0 = time.perf_counter()
            net.train()
            for batch in dm.train_minibatches():
                plain_step(net, opt, batch)
            net.eval()
            with torch.inference_mode():
                for batch in dm.val_dataloader():
                    step_loss(net, batch)
            times.append(time.perf_counter() - t0)
        return times[1:]

    def lstm_kernel_epochs() -> list[float]:
        """Only the recurrent core's forward and backward on the same batches: the floor of a step."""
        _, net, _ = build(cfg)
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            for batch in dm.train_minibatches():
                h, _ = net.rnn(batch["obs"])
                h.sum().backward()
            times.append(time.perf_counter() - t0)
        return times[1:]

    def piece_epochs() -> dict[str, float]:
        """The plain step built up piece by piece (one epoch each, no validation): where its time goes."""
        _, net, _ = build(cfg)
        opt = make_optimizer(params=net.parameters())
        batches = list(dm.train_minibatches())

        def heads(batch):
            a, x, y, _ = net(batch["obs"])
            (a.sum() + x.sum() + y.sum()).backward()

        out = {}
        for name, fn in (("+ heads", heads), ("+ losses and counts", lambda b: reference_loss(net, b).backward()),
                         ("+ zero_grad and Adam", lambda b: plain_step(net, opt, b, reference_loss)),
                         ("+ fused heads, losses and counts", lambda b: fused_step_loss(net, b).backward()),
                         ("+ fused, zero_grad and Adam", lambda b: plain_step(net, opt, b, fused_step_loss))):  # fmt: skip
            t0 = time.perf_counter()
            for batch in batches:
                fn(batch)
            out[name] = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in dm.train_minibatches():
            pass
        out["batch assembly alone"] = time.perf_counter() - t0
        return out

    grouped = cfg.data.steps_per_batch
    lightning, unfused, automatic, plain, kernel, pieces = [], [], [], [], [], []
    for _ in range(rounds):
        L.seed_everything(0, verbose=False)
        lightning += lightning_epochs(grouped)
        L.seed_everything(0, verbose=False)
        unfused += lightning_epochs(grouped, fused_loss=False)
        L.seed_everything(0, verbose=False)
        automatic += lightning_epochs(1, fused_loss=False)
        plain += plain_epochs()
        kernel += lstm_kernel_epochs()
        pieces.append(piece_epochs())
    adam_step_rows(record, cfg)
    lightning_epoch, plain_epoch = statistics.median(lightning), statistics.median(plain)
    automatic_epoch, unfused_epoch = statistics.median(automatic), statistics.median(unfused)
    note = f"median of {len(lightning)} epochs; {threads} thread(s)"
    record("train", "paper recipe: seconds per epoch (Lightning, incl. validation)", f"{lightning_epoch:.2f} s",
           f"{note}; data.steps_per_batch={grouped}, model.fused_loss={fused}, as train.py runs it")  # fmt: skip
    record("train", "the same with the reference loss (model.fused_loss=false)", f"{unfused_epoch:.2f} s", note)
    record("train", "the same, also automatic optimization (data.steps_per_batch=1): the reference step",
           f"{automatic_epoch:.2f} s", note)  # fmt: skip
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
        "goal <= 5 min; without per-epoch checkpointing and MLflow logging",
    )
    record("train", "plain PyTorch loop: seconds per epoch (same data, incl. validation)", f"{plain_epoch:.2f} s",
           f"{note}; model.fused_loss={fused}, as Lightning's")  # fmt: skip
    record("train", "Lightning overhead (Lightning / plain loop)", f"{lightning_epoch / plain_epoch:.2f}x",
           f"goal <= 1.2x; automatic optimization: {automatic_epoch / plain_epoch:.2f}x")  # fmt: skip
    kernel_epoch = statistics.median(kernel)
    kernel_step = kernel_epoch / steps_per_epoch
    record(
        "train",
        "paper recipe epoch (Lightning, incl. validation) / nn.LSTM forward + backward alone",
        f"{lightning_epoch / kernel_epoch:.2f}x",
        f"{lightning_epoch:.2f} s / {kernel_epoch:.2f} s for the same {steps_per_epoch} batches; goal <= 1.3x",
    )
    notes = {"+ heads": "the reference path, cumulative: each row adds its piece to the row above",
             "+ fused heads, losses and counts": "model.fused_loss=true: nn.LSTM and the one op in place of the "
             "three rows above; cumulative again below"}  # fmt: skip
    for name in pieces[0]:
        ms = 1e3 * statistics.median(p[name] for p in pieces) / steps_per_epoch
        record("train", f"per step: nn.LSTM {name}" if name.startswith("+") else f"per step: {name}", f"{ms:.2f} ms",
               notes.get(name, ""))  # fmt: skip
    record(
        "train",
        "nn.LSTM forward + backward alone, per step (the bound)",
        f"{1e3 * kernel_step:.2f} ms",
        f"{kernel_step * steps_per_epoch / plain_epoch:.0%} of a plain-loop epoch; "
        f"150 epochs of it alone: {150 * kernel_step * steps_per_epoch / 60:.1f} min",
    )


def adam_step_rows(record: Recorder, cfg, calls: int = 3000) -> None:
    """One optimizer step on the paper network's parameters (gradients set): torch's fused Adam and LeanAdam."""
    from src.models.optim import LeanAdam

    _, net, _ = build(cfg)
    for p in net.parameters():
        p.grad = torch.randn_like(p)
    times = {}
    for name, opt in (("torch.optim.Adam(fused=True)", torch.optim.Adam(net.parameters(), fused=True)),
                      ("LeanAdam", LeanAdam(net.parameters()))):  # fmt: skip
        opt.step()  # creates the state
        samples = []
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(calls):
                opt.step()
            samples.append((time.perf_counter() - t0) / calls)
        times[name] = min(samples)
    for name, t in times.items():
        record("train", f"one optimizer step, {name}", f"{1e6 * t:.0f} us", "the paper network's 18 tensors; best of 3")


def lightning_epoch_times(cfg, dm, enc, epochs: int, fused_loss: bool | None = None) -> list[float]:
    """Seconds per training epoch (Lightning's validation pass included) of ``epochs`` epochs of the composed
    config's network and optimizer on ``dm`` (grouped as ``dm.steps_per_batch`` says), with no logger or
    checkpoints: the training step's own cost. ``fused_loss``: None takes the config's ``model.fused_loss``."""
    import hydra
    import lightning as L

    from src.models.lit_module import TeacherForcingModule

    class EpochTimer(L.Callback):
        def __init__(self):
            self.times, self._t = [], 0.0

        def on_train_epoch_start(self, trainer, module):
            self._t = time.perf_counter()

        def on_train_epoch_end(self, trainer, module):
            self.times.append(time.perf_counter() - self._t)

    _, net, _ = build(cfg)
    module = TeacherForcingModule(net, optimizer=hydra.utils.instantiate(cfg.model.optimizer),
                                  encoder_config=enc.config(), steps_per_batch=dm.steps_per_batch,
                                  fused_loss=cfg.model.fused_loss if fused_loss is None else fused_loss)  # fmt: skip
    timer = EpochTimer()
    trainer = L.Trainer(accelerator="cpu", max_epochs=epochs, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                        deterministic=True, callbacks=[timer])  # fmt: skip
    trainer.fit(module, datamodule=dm)
    # Train epoch time includes the validation pass that Lightning runs inside it.
    return timer.times
