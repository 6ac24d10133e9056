"""The heads, losses and epoch counts of a step as one autograd op: ``model.fused_loss=true``.

At the paper's batch of 4, each small torch op costs microseconds of dispatch whatever its size, and ~10 µs
right after the LSTM's kernels, when its code paths have gone cold. The reference path runs about 60 such
ops per step, forward and backward: `RecurrentNet`'s three `nn.Linear` heads, then `step_stats`' two
cross-entropies and its counts (docs/performance.md). Here the three heads are one matmul over their stacked
weights; the softmax cross-entropies, their gradient and the counts are one call of a C kernel
(src/models/native), or, where it cannot be built, the same computation in torch ops; the backward pass is
three matmuls.

The losses, epoch counts and gradients are the reference's to float rounding, for every model config and
both place heads, with the kernel and without (tests/test_fused_loss.py). The parameters are the same
`nn.Linear` ones, so checkpoints load into either path.
"""

from __future__ import annotations

import torch

from src.models.metrics import EpochCounts
from src.models.native import softmax_ce_kernel
from src.task.world import NUM_ACTIONS

_PADS: dict[tuple, torch.Tensor] = {}  # constant padding blocks, by (shape, value, dtype, device)
# The C kernel's per-sequence flags, reused: the kernel runs holding the GIL (src/models/native), so one at a time.
_SCRATCH = [torch.empty(1024, dtype=torch.uint8)]


def head_loss_weights(arg_loss_weight: float) -> torch.Tensor:
    """The weights of the three heads' loss sums (action, x, y) in the loss, before the division by the
    number of steps (action) or Place steps (x, y): arg_loss is the mean of the x and y losses."""
    return torch.tensor((1.0, 0.5 * arg_loss_weight, 0.5 * arg_loss_weight))


def fused_loss(
    net, batch: dict, loss_weights: torch.Tensor, counts: EpochCounts | None = None, native: bool = True
) -> torch.Tensor:
    """One batch through ``net`` (a `RecurrentNet`) and its three losses, combined.

    loss = action_loss + arg_loss_weight * arg_loss, as `TeacherForcingModule` combines `step_stats`' two,
    with ``loss_weights`` from `head_loss_weights`. The step's counts go to ``counts`` (None: nowhere).
    ``native=False`` runs the torch implementation even where the C kernel is available.
    """
    h, _ = net.rnn(batch["obs"])
    labels = batch.get("labels_tb")
    if labels is None:  # a batch not from `SequenceBatches`, or one whose labels a hook has changed
        labels = torch.cat((batch["action"].t().unsqueeze(-1), batch["place"].transpose(0, 1)), dim=-1)
    if labels.shape != (h.shape[1], h.shape[0], 3):
        raise ValueError(f"batch['labels_tb'] has shape {tuple(labels.shape)}; expected [T, B, 3] = "
                         f"{[h.shape[1], h.shape[0], 3]} for obs of shape {tuple(batch['obs'].shape)}")  # fmt: skip
    labels = labels.to(torch.int64).contiguous()  # what the C kernel reads
    # Non-tensor arguments travel in one tuple: autograd inspects every argument of `apply`.
    extras = (labels, loss_weights.to(h.dtype), net.grid_size, counts, torch.is_grad_enabled(), native)
    heads = (net.action_head, net.x_head, net.y_head)
    fn = _ClassificationHeads if net.arg_head == "classification" else _RegressionHeads
    return fn.apply(h, *(t for head in heads for t in (head.weight, head.bias)), extras)


def _time_major(h: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int, int]]:
    """h [B, T, H] as rows [T * B, H] in the labels' order. nn.LSTM's batch_first output is a transposed view of
    a time-major buffer: so this needs no copy, and the gradient goes back in the layout the kernel wants."""
    batch_size, t, hidden = h.shape
    return h.transpose(0, 1).reshape(t * batch_size, hidden), (t, batch_size, hidden)


def _pad(shape: tuple, value: float, like: torch.Tensor) -> torch.Tensor:
    key = (shape, value, like.dtype, like.device)
    if key not in _PADS:
        _PADS[key] = torch.full(shape, value, dtype=like.dtype, device=like.device)
    return _PADS[key]


def _scratch(size: int) -> torch.Tensor:
    """A byte buffer of at least ``size`` for the C kernel's per-sequence flags, reused across calls."""
    if _SCRATCH[0].numel() < size:
        _SCRATCH[0] = torch.empty(size, dtype=torch.uint8)
    return _SCRATCH[0]


def _softmax_ce_torch(z, labels, loss_weights, batch_size: int, counts: EpochCounts | None, want_dz: bool):
    """What the C kernel computes, in torch ops: (loss, d loss / d z or None) for logits z [N, 3, K] and
    labels [N, 3] (-1: none); adds the step's counts to ``counts``."""
    idx = labels.clamp(min=0).unsqueeze(-1)
    nll, e, s = _cross_entropy(z, idx)
    valid, head_sums, n_valid, coef = _weighted_sums(nll.squeeze(-1), labels, loss_weights)
    if counts is not None:
        _add_counts(counts, z.argmax(-1), labels, valid, n_valid, head_sums, batch_size)
    dz = _cross_entropy_grad(e, s, idx, (valid * coef).unsqueeze(-1)) if want_dz else None
    return head_sums.dot(coef), dz


def _cross_entropy(z, idx):
    """Per-row cross-entropy [..., 1] of logits z [..., C] against indices idx [..., 1], and what its gradient
    needs: exp(z - max) and its sum."""
    m = z.amax(-1, keepdim=True)
    e = (z - m).exp_()  # padding logits are -inf: exp 0
    s = e.sum(-1, keepdim=True)
    return s.log().add_(m).sub_(z.gather(-1, idx)), e, s


def _cross_entropy_grad(e, s, idx, g):
    """g * (softmax - onehot(idx)): the gradient of g * `_cross_entropy` in the logits (g 0 where no label)."""
    return (e / s).mul_(g).scatter_add_(-1, idx, -g)


def _weighted_sums(nll, labels, loss_weights):
    """(valid, per-head loss sums, labelled rows per head, coef) for per-head losses nll [N, 3]; the loss is
    sums . coef: each head's mean over its labelled rows, weighted by ``loss_weights``."""
    valid = labels >= 0
    n_valid = valid.sum(0)  # steps, places, places
    return valid, (nll * valid).sum(0), n_valid, loss_weights / n_valid.clamp(min=1)


def _add_counts(counts: EpochCounts, pred, labels, valid, n_valid, loss_sums, batch_size: int) -> None:
    ok = pred == labels  # False wherever there is no label
    # A sequence is right when every label it has is matched (no label: nothing to match). Rows are time-major.
    seq_ok = (ok >= valid).view(-1, batch_size, 3).amin((0, 2))
    counts.add_parts(ok, seq_ok, n_valid, loss_sums)


class _ClassificationHeads(torch.autograd.Function):
    """Action, x and y heads as one [N, 3, K] block of logits, K = max(actions, cells): a head's missing rows
    get weight 0 and bias -inf, so they add nothing to a softmax and are never an argmax. The forward pass
    also computes d loss / d logits, so the backward pass is three matmuls."""

    @staticmethod
    def forward(ctx, h, wa, ba, wx, bx, wy, by, extras):
        labels, loss_weights, grid_size, counts, want_dz, native = extras
        hf, (t, batch_size, hidden) = _time_major(h)
        n, k = t * batch_size, max(NUM_ACTIONS, grid_size)
        ctx.shape, ctx.rows = (t, batch_size, hidden, k), (wa.shape[0], wx.shape[0], wy.shape[0])
        w_parts, b_parts = [], []
        for w, b in ((wa, ba), (wx, bx), (wy, by)):
            w_parts.append(w)
            b_parts.append(b)
            if w.shape[0] < k:
                w_parts.append(_pad((k - w.shape[0], hidden), 0.0, w))
                b_parts.append(_pad((k - w.shape[0],), float("-inf"), b))
        weight = torch.cat(w_parts)
        z = torch.addmm(torch.cat(b_parts), hf, weight.t())
        kernel = softmax_ce_kernel() if native and z.device.type == "cpu" and z.dtype == torch.float32 else None
        if kernel is not None:
            loss, dz = z.new_empty(()), torch.empty_like(z) if want_dz else None
            running = counts.running_vector() if counts is not None else None
            scratch = _scratch(batch_size)
            kernel(z.data_ptr(), n, k, labels.data_ptr(), loss_weights.data_ptr(), batch_size, loss.data_ptr(),
                   dz.data_ptr() if dz is not None else None, running.data_ptr() if running is not None else None,
                   scratch.data_ptr())  # fmt: skip
        else:
            loss, dz = _softmax_ce_torch(z.view(n, 3, k), labels.reshape(n, 3), loss_weights, batch_size, counts,
                                         want_dz)  # fmt: skip
        ctx.save_for_backward(hf, weight, dz)
        return loss

    @staticmethod
    def backward(ctx, grad_loss):
        hf, weight, dz = ctx.saved_tensors
        t, batch_size, hidden, k = ctx.shape
        # The loss's gradient is 1 unless a caller scales the loss; on the CPU reading it costs no sync.
        if grad_loss.device.type != "cpu" or grad_loss.item() != 1.0:
            dz = dz * grad_loss
        dz = dz.view(t * batch_size, 3 * k)
        dw, db, dh = dz.t().mm(hf), dz.sum(0), dz.mm(weight).view(t, batch_size, hidden).transpose(0, 1)
        grads = []
        for i, r in enumerate(ctx.rows):
            grads += [dw[i * k : i * k + r], db[i * k : i * k + r]]
        return (dh, *grads, None)


class _RegressionHeads(torch.autograd.Function):
    """Action logits [N, 4] and the x, y heads' sigmoids [N, 2] from one [N, 6] matmul; torch ops only."""

    @staticmethod
    def forward(ctx, h, wa, ba, wx, bx, wy, by, extras):
        labels, loss_weights, grid_size, counts, _, _ = extras
        hf, ctx.shape = _time_major(h)
        batch_size, scale = ctx.shape[1], grid_size - 1
        weight = torch.cat((wa, wx, wy))
        z = torch.addmm(torch.cat((ba, bx, by)), hf, weight.t())
        za, xy = z[:, :NUM_ACTIONS], z[:, NUM_ACTIONS:].sigmoid()
        labels = labels.reshape(-1, 3)
        idx = labels[:, :1].clamp(min=0)
        nll_action, e, s = _cross_entropy(za, idx)
        # Squared error in the [0, 1] scale; off Place steps `_weighted_sums` multiplies it by 0.
        err = xy - labels[:, 1:].clamp(min=0).to(xy.dtype) / scale
        valid, head_sums, n_valid, coef = _weighted_sums(torch.cat((nll_action, err.square()), dim=-1), labels,
                                                         loss_weights)  # fmt: skip
        if counts is not None:
            cells = (xy * scale).round_().clamp_(0, scale).long()
            pred = torch.cat((za.argmax(-1, keepdim=True), cells), dim=-1)
            _add_counts(counts, pred, labels, valid, n_valid, head_sums, batch_size)
        ctx.save_for_backward(hf, weight, e, s, idx, valid, coef, xy, err)
        return head_sums.dot(coef)

    @staticmethod
    def backward(ctx, grad_loss):
        hf, weight, e, s, idx, valid, coef, xy, err = ctx.saved_tensors
        t, batch_size, hidden = ctx.shape
        g = valid * (coef * grad_loss)  # [N, 3]
        dza = _cross_entropy_grad(e, s, idx, g[:, :1])
        dxy = (2 * g[:, 1:]) * err * xy * (1 - xy)  # d/dz of g * (sigmoid(z) - target)^2
        dz = torch.cat((dza, dxy), dim=-1)
        dw, db, dh = dz.t().mm(hf), dz.sum(0), dz.mm(weight).view(t, batch_size, hidden).transpose(0, 1)
        a = NUM_ACTIONS
        return (dh, dw[:a], db[:a], dw[a : a + 1], db[a : a + 1], dw[a + 1 :], db[a + 1 :], None)
