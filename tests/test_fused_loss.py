"""The fused step (``model.fused_loss=true``, src/models/fused.py) against the reference (``false``): RecurrentNet's
heads, then `step_stats`. Same losses, epoch counts and gradients to float rounding, for every model config and
both place heads, with the C kernel and with its torch implementation; a Lightning fit ends on the same weights;
checkpoints hold the same keys either way; without a C compiler the fused step still runs."""

from __future__ import annotations

import copy

import lightning as L
import pytest
import torch

from src.models import native
from src.models.fused import fused_loss, head_loss_weights
from src.models.metrics import EpochCounts, count_dict, step_stats
from src.task.world import PLACE
from tests.conftest import small_training_setup

MODELS = ["lstm1", "lstm2", "lstm3", "lstm3_wide", "gru3"]
HEADS = ["classification", "regression"]
ARG_LOSS_WEIGHT = 2.0  # not 1, so that a weight applied to the wrong head shows


def _module_and_data(tmp_path, model: str, arg_head: str, fused: bool, n_train: int = 48):
    enc = "discrete" if arg_head == "classification" else "continuous"
    _, module, dm = small_training_setup(tmp_path, [f"model={model}", f"model.arg_head={arg_head}", f"encoding={enc}",
                                                    f"data.n_train={n_train}", f"model.arg_loss_weight={ARG_LOSS_WEIGHT}",
                                                    f"model.fused_loss={fused}"])  # fmt: skip
    return module, dm


def _labels_from_predictions(net, batch: dict, right: int) -> dict:
    """A copy of ``batch`` relabelled with the network's own predictions: the first ``right`` sequences wholly
    (so they are right), the others on their Place steps' cells only, one x a cell off: right and wrong
    sequences, coordinates and places to count."""
    with torch.no_grad():
        a, x, y, _ = net(batch["obs"])
    cells = net.place_cells(x, y)
    out = {k: v.clone() for k, v in batch.items() if k != "labels_tb"}  # the fused op rebuilds it from these
    real = out["mask"][:right]
    out["action"][:right] = torch.where(real, a[:right].argmax(-1), -1)
    out["place_mask"] = out["action"] == PLACE
    out["place"] = torch.where(out["place_mask"][..., None], cells, -1)
    t = out["place_mask"][right].nonzero()[-1, 0]  # every episode places three times
    out["place"][right, t, 0] = (out["place"][right, t, 0] + 1) % net.grid_size
    return out


def _reference(net, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
    a, x, y, _ = net(batch["obs"])
    action_loss, arg_loss, counts = step_stats(a, x, y, batch, net.arg_head, net.grid_size)
    return action_loss + ARG_LOSS_WEIGHT * arg_loss, counts


# The C kernel serves the classification heads; regression runs torch ops either way.
IMPLEMENTATIONS = [(h, n) for h in HEADS for n in ((True, False) if h == "classification" else (False,))]


@pytest.mark.parametrize("arg_head,use_kernel", IMPLEMENTATIONS)
@pytest.mark.parametrize("model", MODELS)
def test_fused_losses_counts_and_gradients_equal_the_reference(tmp_path, model, arg_head, use_kernel):
    if use_kernel:
        assert native.softmax_ce_kernel() is not None, "the C kernel must build here (cc on PATH)"
    module, dm = _module_and_data(tmp_path, model, arg_head, fused=True, n_train=40)
    net = module.net
    weights = head_loss_weights(ARG_LOSS_WEIGHT)
    batches = list(dm.train_minibatches())  # 16, 16 and a short 8
    batches[0] = _labels_from_predictions(net, batches[0], right=3)
    ref_counts, fused_counts = EpochCounts(), EpochCounts()
    for batch in batches:
        net.zero_grad()
        loss, counts = _reference(net, batch)
        loss.backward()
        ref_grads = [p.grad.clone() for p in net.parameters()]
        ref_counts.add_vector(counts)

        net.zero_grad()
        fused = fused_loss(net, batch, weights, fused_counts, native=use_kernel)
        fused.backward()
        torch.testing.assert_close(fused, loss, rtol=1e-6, atol=1e-6)
        for (name, p), g in zip(net.named_parameters(), ref_grads, strict=True):
            assert g.abs().max() > 0, f"{name}: the reference gives no gradient, so the comparison is empty"
            torch.testing.assert_close(p.grad, g, rtol=1e-5, atol=1e-7, msg=f"{model}/{arg_head}: {name}")
    ref, fused = count_dict(ref_counts.total()), count_dict(fused_counts.total())
    for k, v in ref.items():  # the integer counts equal, the loss sums to rounding
        assert fused[k] == (v if k not in ("action_loss_sum", "arg_loss_sum") else pytest.approx(v, rel=1e-6)), k
    # The labelled-from-predictions sequences make every count non-trivial.
    assert 3 <= ref["seq_correct"] < ref["seqs"] and 0 < ref["place_correct"] < ref["places"]
    assert 0 < ref["coord_correct"] < 2 * ref["places"]
    assert ref["seqs"] == 40


@pytest.mark.parametrize("use_kernel", [True, False])
def test_fused_step_under_no_grad_gives_the_same_counts(tmp_path, use_kernel):
    """Validation runs the fused op without autograd: the same counts, and no graph."""
    module, dm = _module_and_data(tmp_path, "lstm3", "classification", fused=True)
    batch = next(iter(dm.val_dataloader()))
    acc = EpochCounts()
    with torch.no_grad():
        loss = fused_loss(module.net, batch, head_loss_weights(ARG_LOSS_WEIGHT), acc, native=use_kernel)
        ref_loss, counts = _reference(module.net, batch)
    assert not loss.requires_grad
    torch.testing.assert_close(loss, ref_loss)
    assert torch.equal(acc.total()[:7], counts[:7])


@pytest.mark.parametrize("arg_head", HEADS)
def test_a_fused_fit_ends_on_the_reference_fits_weights_and_metrics(tmp_path, arg_head):
    """Two epochs through Lightning (grouped steps, validation), one module per path from the same weights."""
    fits = {}
    for fused in (False, True):
        module, dm = _module_and_data(tmp_path / str(fused), "lstm3", arg_head, fused=fused)
        assert module.fused_loss is fused
        trainer = L.Trainer(accelerator="cpu", max_epochs=2, logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                            deterministic=True)  # fmt: skip
        untrained = copy.deepcopy(module.net.state_dict())
        trainer.fit(module, datamodule=dm)
        fits[fused] = (untrained, module.net.state_dict(), dict(trainer.callback_metrics))
    (u0, w0, m0), (u1, w1, m1) = fits[False], fits[True]
    assert all(torch.equal(u0[k], u1[k]) for k in u0), "both fits start from the same weights"
    assert any(not torch.equal(u0[k], w0[k]) for k in u0), "the fit trains"
    # Adam divides by the root of the squared gradient, so rounding-sized differences in near-zero gradients
    # become update differences well above rounding: 2e-5 after 6 steps at lr 0.01, which can move 0.06.
    for k in w0:
        torch.testing.assert_close(w1[k], w0[k], rtol=1e-3, atol=1e-4, msg=k)
    assert set(m0) == set(m1) and {"train/loss", "val/seq_acc", "val/place_acc"} <= set(m0)
    for k in m0:
        assert float(m1[k]) == pytest.approx(float(m0[k]), rel=1e-4, abs=1e-6), k


def test_checkpoints_hold_the_same_keys_with_either_path(tmp_path):
    fused, _ = _module_and_data(tmp_path / "a", "lstm3", "classification", fused=True)
    reference, _ = _module_and_data(tmp_path / "b", "lstm3", "classification", fused=False)
    state = fused.state_dict()
    assert list(state) == list(reference.state_dict())
    assert not any("loss_weights" in k for k in state)
    reference.load_state_dict(state)  # strict: no key missing or extra
    assert all(torch.equal(v, reference.state_dict()[k]) for k, v in state.items())


def test_epoch_counts_refuses_an_empty_epoch():
    with pytest.raises(ValueError, match="no step"):
        EpochCounts().total()


def test_without_a_c_compiler_the_fused_step_runs_its_torch_implementation(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setenv("SWAP_NATIVE_CACHE", str(tmp_path / "native"))
    native.softmax_ce_kernel.cache_clear()
    try:
        with caplog.at_level("WARNING"):
            assert native.softmax_ce_kernel() is None
        assert "no C compiler" in caplog.text and "torch implementation" in caplog.text
        module, dm = _module_and_data(tmp_path, "lstm3", "classification", fused=True)
        batch = next(iter(dm.train_minibatches()))
        loss = fused_loss(module.net, batch, head_loss_weights(ARG_LOSS_WEIGHT), EpochCounts())
        torch.testing.assert_close(loss, _reference(module.net, batch)[0])
    finally:
        native.softmax_ce_kernel.cache_clear()


def test_the_kernel_is_built_once_into_its_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SWAP_NATIVE_CACHE", str(tmp_path / "native"))
    native.softmax_ce_kernel.cache_clear()
    try:
        assert native.softmax_ce_kernel() is not None
        (built,) = (tmp_path / "native").iterdir()
        assert built.suffix == ".so" and native._build() == built  # a second build finds it
    finally:
        native.softmax_ce_kernel.cache_clear()


def test_batches_carry_their_labels_time_major_for_the_fused_op(tmp_path):
    _, dm = _module_and_data(tmp_path, "lstm3", "classification", fused=True)
    for batch in (next(iter(dm.train_minibatches())), next(iter(dm.val_dataloader()))):
        expected = torch.cat((batch["action"].t().unsqueeze(-1), batch["place"].transpose(0, 1)), dim=-1)
        assert batch["labels_tb"].is_contiguous() and torch.equal(batch["labels_tb"], expected)


def test_labels_of_another_shape_are_refused_and_of_another_int_type_read_right(tmp_path):
    module, dm = _module_and_data(tmp_path, "lstm3", "classification", fused=True)
    batch = next(iter(dm.train_minibatches()))
    weights = head_loss_weights(ARG_LOSS_WEIGHT)
    expected = fused_loss(module.net, batch, weights)
    with pytest.raises(ValueError, match="labels_tb"):
        fused_loss(module.net, {**batch, "labels_tb": batch["labels_tb"][:2]}, weights)
    narrow = fused_loss(module.net, {**batch, "labels_tb": batch["labels_tb"].int()}, weights)
    assert torch.equal(narrow, expected)


def test_a_changed_arg_loss_weight_reaches_the_fused_loss(tmp_path):
    """A callback may anneal model.arg_loss_weight: the fused path's per-head weights follow it."""
    module, dm = _module_and_data(tmp_path, "lstm3", "classification", fused=True)
    module.arg_loss_weight = 0.5
    assert torch.equal(module.head_loss_weights, head_loss_weights(0.5))
    batch = next(iter(dm.train_minibatches()))
    a, x, y, _ = module.net(batch["obs"])
    action_loss, arg_loss, _ = step_stats(a, x, y, batch)
    torch.testing.assert_close(module._step(batch, "train"), action_loss + 0.5 * arg_loss)
