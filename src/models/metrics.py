"""Masked losses and counts for the three heads. Padding never enters a loss or a metric.

`step_stats` returns summed counts so that epoch metrics are exact ratios over all steps (not a
mean of batch means), and no value leaves the graph to the host until the epoch ends.

Padding is excluded by the batch's label convention (see `SequenceBatches`): ``action`` is -1 on
padded steps and ``place`` is -1 off Place steps, so the cross-entropies use ``ignore_index=-1``
and an argmax (always >= 0) never matches a -1 label. This avoids boolean-mask indexing, whose
gather/scatter dominated the per-step cost at batch 4 on CPU (see docs/benchmarks.md).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

IGNORE = -1
# Keys accumulated over an epoch, in the order of the counts vector `step_stats` returns.
COUNT_KEYS = (
    "steps",
    "action_correct",
    "places",
    "coord_correct",
    "place_correct",
    "seqs",
    "seq_correct",
    "action_loss_sum",
    "arg_loss_sum",
)


def step_stats(
    action_logits, x_out, y_out, batch, arg_head: str = "classification", grid_size: int | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Losses (means over real steps / Place steps) and detached counts for one batch.

    action_logits [B, T, 4]; x_out/y_out: logits [B, T, G] (``arg_head="classification"``) or values in
    [0, 1] of shape [B, T, 1] (``"regression"``, with ``grid_size`` to scale the target cells); batch as
    built by `SequenceBatches` (action [B, T] with -1 on padding, place [B, T, 2] with -1 off Place,
    mask/place_mask [B, T]). Returns (action_loss, arg_loss, counts) with counts a float64 vector
    [len(COUNT_KEYS)]; arg_loss is the mean of the x and y losses (cross-entropy, or squared error in the
    [0, 1] scale). Argument metrics compare decoded cells (argmax, or the nearest cell) with the labels.
    """
    mask, place_mask = batch["mask"], batch["place_mask"]
    action, place = batch["action"], batch["place"]
    action_loss = F.cross_entropy(action_logits.flatten(0, 1), action.flatten(), ignore_index=IGNORE, reduction="sum")
    if arg_head == "classification":
        xy_logits = torch.stack((x_out, y_out), dim=2)  # [B, T, 2, G]
        arg_loss = 0.5 * F.cross_entropy(xy_logits.flatten(0, 2), place.flatten(), ignore_index=IGNORE, reduction="sum")
        cells = xy_logits.detach().argmax(-1)
    else:
        scale = grid_size - 1
        xy = torch.cat((x_out, y_out), dim=-1)  # [B, T, 2] in [0, 1]
        target = place.clamp(min=0).to(xy.dtype) / scale
        # Multiplying by the mask (not indexing with it) keeps the step free of gather/scatter.
        arg_loss = 0.5 * ((xy - target).square() * place_mask.unsqueeze(-1).to(xy.dtype)).sum()
        cells = (xy.detach() * scale).round().clamp(0, scale).long()

    with torch.no_grad():
        action_ok = action_logits.argmax(-1) == action  # False on padding (label -1)
        xy_ok = cells == place  # [B, T, 2], False off Place (label -1)
        both_ok = xy_ok.all(-1)
        # A step is right if its action is right and, on Place steps, both coordinates are.
        step_ok = action_ok & (both_ok | ~place_mask)
        seq_ok = (step_ok | ~mask).all(dim=1)
        n_steps, n_places = mask.sum(), place_mask.sum()
        # Integer counts stacked once, then float64 (exact however large the split) with the two loss sums:
        # four ops instead of a cast per count, a cost that shows at batch 4 (docs/performance.md).
        ints = torch.stack(
            (
                n_steps,
                action_ok.sum(),
                n_places,
                xy_ok.sum(),
                both_ok.sum(),
                n_steps.new_tensor(mask.shape[0]),
                seq_ok.sum(),
            )
        )
        counts = torch.cat((ints.double(), torch.stack((action_loss, arg_loss)).double()))
    return action_loss / n_steps.clamp(min=1), arg_loss / n_places.clamp(min=1), counts


def count_dict(counts: torch.Tensor) -> dict[str, float]:
    """The counts vector of `step_stats` (or a sum of them) by name."""
    return dict(zip(COUNT_KEYS, counts.tolist(), strict=True))


def epoch_metrics(counts: torch.Tensor, arg_loss_weight: float = 1.0) -> dict[str, float]:
    """Epoch metrics from summed counts (names without the split prefix)."""
    c = count_dict(counts)
    steps, places = max(c["steps"], 1.0), max(c["places"], 1.0)
    action_loss, arg_loss = c["action_loss_sum"] / steps, c["arg_loss_sum"] / places
    return {
        "loss": action_loss + arg_loss_weight * arg_loss,
        "action_loss": action_loss,
        "arg_loss": arg_loss,
        "action_acc": c["action_correct"] / steps,
        "arg_acc": c["coord_correct"] / (2.0 * places),
        "place_acc": c["place_correct"] / places,
        "seq_acc": c["seq_correct"] / max(c["seqs"], 1.0),
    }
