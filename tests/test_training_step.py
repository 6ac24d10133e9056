"""The training step is the reference: Lightning's automatic optimization of `TeacherForcingModule` gives, bit for bit,
the weights of a plain PyTorch loop (the network's heads, `step_stats`, zero_grad, backward, ``torch.optim.Adam``) for
every model config and both heads; and Lightning's own step features (gradient clipping, accumulation) act on it."""

from __future__ import annotations

import copy

import lightning as L
import pytest
import torch

from src.data.datamodule import ExpertDataModule
from src.models.metrics import step_stats
from tests.helpers import small_training_setup

MODELS = ["lstm1", "lstm2", "lstm3", "lstm3_wide", "gru3"]
HEADS = ["classification", "regression"]


def _module_and_data(tmp_path, model: str, arg_head: str, scheduler: str = "none"):
    return small_training_setup(
        tmp_path, [f"model={model}", f"model.arg_head={arg_head}", f"scheduler={scheduler}", "data.n_train=48"]
    )


def _reference_fit(module, dm: ExpertDataModule, epochs: int) -> list[torch.Tensor]:
    """The step written out in plain PyTorch: the net's heads, `step_stats`, zero_grad, backward, the
    config's torch.optim.Adam; the scheduler stepped per epoch."""
    net = module.net
    opt = module.optimizer_factory(params=net.parameters())
    assert type(opt) is torch.optim.Adam  # the config's optimizer is torch's own  # noqa: E721
    sched = module.scheduler_factory(optimizer=opt) if module.scheduler_factory else None
    loader = dm.train_dataloader()
    for epoch in range(epochs):
        loader.sampler.set_epoch(epoch)
        for batch in loader:
            a, x, y, _ = net(batch["obs"])
            action_loss, arg_loss, _ = step_stats(a, x, y, batch, net.arg_head, net.grid_size)
            loss = action_loss + module.arg_loss_weight * arg_loss
            opt.zero_grad()
            loss.backward()
            opt.step()
        if sched is not None:
            sched.step()
    return [p.detach().clone() for p in net.parameters()]


def _fit(module, dm, **trainer_kwargs) -> L.Trainer:
    trainer = L.Trainer(
        accelerator="cpu",
        max_epochs=2,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        limit_val_batches=0,
        deterministic=True,
        **trainer_kwargs,
    )
    trainer.fit(module, datamodule=dm)
    return trainer


# The paper's lstm3 with classification heads in the quick loop; every other config in the full suite.
@pytest.mark.parametrize(
    "model,arg_head",
    [
        pytest.param(m, h, marks=() if (m, h) == ("lstm3", "classification") else pytest.mark.slow)
        for m in MODELS
        for h in HEADS
    ],
)
def test_lightning_step_equals_the_plain_reference_step(tmp_path, model, arg_head):
    """With a cosine schedule, 3 minibatches per epoch, 2 epochs."""
    cfg, module, dm = _module_and_data(tmp_path, model, arg_head, "cosine")
    assert module.automatic_optimization
    untrained = [p.detach().clone() for p in module.net.parameters()]
    expected = _reference_fit(copy.deepcopy(module), dm, epochs=2)
    trainer = _fit(module, dm)
    assert trainer.global_step == 2 * 3, "one optimizer step per minibatch, 3 minibatches per epoch"
    got = [p.detach() for p in module.net.parameters()]
    assert len(got) == len(expected)
    assert all(torch.equal(g, e) for g, e in zip(got, expected, strict=True)), f"{model}/{arg_head} drifted"
    # The fit moved the weights at all (a fit that trains nothing would pass the comparison trivially).
    assert not all(torch.equal(g, p) for g, p in zip(got, untrained, strict=True))


@pytest.mark.slow
def test_gradient_clipping_and_accumulation_act_on_the_default_step(tmp_path):
    """trainer.gradient_clip_val and trainer.accumulate_grad_batches are Lightning's, on the default recipe's step:
    accumulating 2 halves the optimizer steps; clipping to a small norm changes the weights."""
    weights = {}
    for name, kwargs in (
        ("plain", {}),
        ("clip", {"gradient_clip_val": 1e-3}),
        ("accumulate", {"accumulate_grad_batches": 2}),
    ):
        _, module, dm = _module_and_data(tmp_path / name, "lstm3", "classification")
        trainer = _fit(module, dm, **kwargs)
        assert trainer.global_step == (2 * 2 if name == "accumulate" else 2 * 3)
        weights[name] = [p.detach() for p in module.net.parameters()]
    for name in ("clip", "accumulate"):
        assert not all(torch.equal(a, b) for a, b in zip(weights["plain"], weights[name], strict=True)), name
