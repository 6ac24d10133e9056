"""The training step's fast parts change no number: Lightning's step, automatic or grouped (data.steps_per_batch),
equals a plain PyTorch reference step, and `LeanAdam` equals ``torch.optim.Adam(fused=True)``, bit for bit, for
every model config. (The fused loss against the reference loss, to float rounding: tests/test_fused_loss.py.)"""

from __future__ import annotations

import copy

import lightning as L
import pytest
import torch

from src.data.datamodule import SwapDataModule
from src.models.fused import fused_loss
from src.models.metrics import step_stats
from src.models.optim import LeanAdam
from tests.conftest import small_training_setup

MODELS = ["lstm1", "lstm2", "lstm3", "lstm3_wide", "gru3"]
HEADS = ["classification", "regression"]


def _module_and_data(
    tmp_path, model: str, arg_head: str, scheduler: str = "none", steps_per_batch: int = 1, fused: bool = True
):
    return small_training_setup(tmp_path, [f"model={model}", f"model.arg_head={arg_head}", f"scheduler={scheduler}",
                                           "data.n_train=48", f"data.steps_per_batch={steps_per_batch}",
                                           f"model.fused_loss={fused}"])  # fmt: skip


def _reference_fit(module, dm: SwapDataModule, epochs: int) -> list[torch.Tensor]:
    """The step written out in plain PyTorch: loss (by the module's path), zero_grad, backward,
    torch.optim.Adam(fused=True)."""
    net = module.net
    opt = torch.optim.Adam(net.parameters(), **{k: v for k, v in module.optimizer_factory.keywords.items()
                                                 if k != "fused"}, fused=True)  # fmt: skip
    sched = module.scheduler_factory(optimizer=opt) if module.scheduler_factory else None
    loader = dm.train_minibatches()
    for epoch in range(epochs):
        loader.sampler.set_epoch(epoch)
        for batch in loader:
            if module.fused_loss:
                loss = fused_loss(net, batch, module.head_loss_weights)
            else:
                a, x, y, _ = net(batch["obs"])
                action_loss, arg_loss, _ = step_stats(a, x, y, batch, net.arg_head, net.grid_size)
                loss = action_loss + module.arg_loss_weight * arg_loss
            opt.zero_grad()
            loss.backward()
            opt.step()
        if sched is not None:
            sched.step()
    return [p.detach().clone() for p in net.parameters()]


CASES = [(m, h, False) for m in MODELS for h in HEADS] + [("lstm3", h, True) for h in HEADS]


@pytest.mark.parametrize("steps_per_batch", [1, 2])
@pytest.mark.parametrize("model,arg_head,reference_loss", CASES)
def test_lightning_step_equals_the_plain_reference_step(tmp_path, model, arg_head, reference_loss, steps_per_batch):
    """Automatic optimization (steps_per_batch=1) and grouped manual steps (2: 3 minibatches per epoch, so
    a full group and a short one) both give the weights of the plain loop, with a cosine schedule; with the
    fused loss (the default) and, for lstm3, the reference loss."""
    cfg, module, dm = _module_and_data(tmp_path, model, arg_head, "cosine", steps_per_batch, fused=not reference_loss)
    assert module.fused_loss is not reference_loss
    assert module.automatic_optimization == (steps_per_batch == 1)
    assert len(dm.train_dataloader()) == (3 + steps_per_batch - 1) // steps_per_batch
    assert isinstance(module.optimizer_factory(params=module.parameters()), LeanAdam)
    untrained = [p.detach().clone() for p in module.net.parameters()]
    expected = _reference_fit(copy.deepcopy(module), dm, epochs=2)
    trainer = L.Trainer(accelerator="cpu", max_epochs=2, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                        limit_val_batches=0, deterministic=True)  # fmt: skip
    trainer.fit(module, datamodule=dm)
    # Grouped steps call torch directly when no hook listens, and count Lightning's optimizer steps themselves.
    assert module._direct_steps == (steps_per_batch > 1)
    assert trainer.global_step == 2 * 3, "one optimizer step per minibatch, 3 minibatches per epoch"
    got = [p.detach() for p in module.net.parameters()]
    assert len(got) == len(expected)
    assert all(torch.equal(g, e) for g, e in zip(got, expected, strict=True)), f"{model}/{arg_head} drifted"
    # The fit moved the weights at all (a fit that trains nothing would pass the comparison trivially).
    assert not all(torch.equal(g, p) for g, p in zip(got, untrained, strict=True))


def _random_grads(params, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    for p in params:
        p.grad = torch.randn(p.shape, generator=g)


@pytest.mark.parametrize("kwargs", [{}, {"weight_decay": 0.01}, {"weight_decay": 0.01, "decoupled_weight_decay": True},
                                    {"amsgrad": True}, {"fused": False}])  # fmt: skip
def test_lean_adam_equals_torch_adam_and_their_states_interchange(kwargs):
    def net():
        torch.manual_seed(0)
        return torch.nn.LSTM(7, 5, 2)

    a, b = net(), net()
    ref = torch.optim.Adam(a.parameters(), lr=1e-2, **{"fused": True, **kwargs})
    lean = LeanAdam(b.parameters(), lr=1e-2, **kwargs)
    for step in range(4):
        _random_grads(a.parameters(), step)
        _random_grads(b.parameters(), step)
        ref.step()
        lean.step()
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters(), strict=True))
    # A checkpoint of one loads into the other and continues identically.
    swapped = torch.optim.Adam(b.parameters(), lr=1e-2, **{"fused": True, **kwargs})
    swapped.load_state_dict(lean.state_dict())
    lean_again = LeanAdam(a.parameters(), lr=1e-2, **kwargs)
    lean_again.load_state_dict(ref.state_dict())
    _random_grads(a.parameters(), 9)
    _random_grads(b.parameters(), 9)
    swapped.step()
    lean_again.step()
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters(), strict=True))


def test_lean_adam_runs_step_hooks_and_skips_a_parameter_without_gradient_as_torch_does():
    torch.manual_seed(0)
    a = torch.nn.LSTM(7, 5, 2)
    b = copy.deepcopy(a)
    ref, lean = torch.optim.Adam(a.parameters(), lr=1e-2, fused=True), LeanAdam(b.parameters(), lr=1e-2)
    calls = []
    lean.register_step_pre_hook(lambda opt, args, kwargs: calls.append("pre"))
    lean.register_step_post_hook(lambda opt, args, kwargs: calls.append("post"))
    for step in range(4):
        _random_grads(a.parameters(), step)
        _random_grads(b.parameters(), step)
        if step == 2:  # one parameter gets no gradient this step: torch skips it, and so must LeanAdam
            next(a.parameters()).grad = None
            next(b.parameters()).grad = None
        ref.step()
        lean.step()
    assert calls == ["pre", "post"] * 4
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters(), strict=True))
    steps = [s["step"].item() for s in lean.state.values()]
    assert steps == [s["step"].item() for s in ref.state.values()] and steps[0] == 3.0 and steps[1] == 4.0
    lean.zero_grad()
    assert all(p.grad is None for p in b.parameters())


class _CountHooks(L.Callback):
    def __init__(self):
        self.calls = {"on_before_backward": 0, "on_after_backward": 0, "on_before_optimizer_step": 0}

    def on_before_backward(self, trainer, pl_module, loss):
        self.calls["on_before_backward"] += 1

    def on_after_backward(self, trainer, pl_module):
        self.calls["on_after_backward"] += 1

    def on_before_optimizer_step(self, trainer, pl_module, optimizer):
        self.calls["on_before_optimizer_step"] += 1


def test_a_callback_on_the_step_hooks_gets_every_minibatch_and_the_same_weights(tmp_path):
    """A callback that listens to backward or optimizer-step hooks turns the direct steps off: it is called once
    per minibatch, and the weights are those of the direct steps."""
    weights = {}
    for listen in (False, True):
        _, module, dm = _module_and_data(tmp_path / str(listen), "lstm3", "classification", "cosine", 2)
        hooks = _CountHooks()
        trainer = L.Trainer(accelerator="cpu", max_epochs=2, logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                            limit_val_batches=0, deterministic=True, callbacks=[hooks] if listen else [])  # fmt: skip
        trainer.fit(module, datamodule=dm)
        assert module._direct_steps is not listen and trainer.global_step == 6
        assert hooks.calls == dict.fromkeys(hooks.calls, 6 if listen else 0)
        weights[listen] = [p.detach() for p in module.net.parameters()]
    assert all(torch.equal(a, b) for a, b in zip(weights[False], weights[True], strict=True))


def test_lean_adam_follows_torch_after_its_state_is_cleared_and_under_a_grad_scaler():
    torch.manual_seed(0)
    a = torch.nn.LSTM(7, 5, 2)
    b = copy.deepcopy(a)
    ref, lean = torch.optim.Adam(a.parameters(), lr=1e-2, fused=True), LeanAdam(b.parameters(), lr=1e-2)
    for step in range(3):
        _random_grads(a.parameters(), step)
        _random_grads(b.parameters(), step)
        ref.step()
        lean.step()
    ref.state.clear()  # torch starts the moments afresh; so must LeanAdam, not keep its cached ones
    lean.state.clear()
    for step in range(3, 5):
        _random_grads(a.parameters(), step)
        _random_grads(b.parameters(), step)
        ref.step()
        lean.step()
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters(), strict=True))
    assert [s["step"].item() for s in lean.state.values()] == [2.0] * len(lean.state)
    # A GradScaler that finds an inf skips the step (torch's Adam reads its found_inf); LeanAdam must too.
    for opt, net in ((ref, a), (lean, b)):
        scaler = torch.amp.GradScaler("cpu")
        loss = sum(p.sum() for p in net.parameters()) * float("inf")
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()
    assert all(torch.equal(p, q) and p.isfinite().all() for p, q in zip(a.parameters(), b.parameters(), strict=True))
