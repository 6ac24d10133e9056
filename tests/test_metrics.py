"""Padding never counts: losses and accuracies equal those of the unpadded sequences."""

from __future__ import annotations

import torch

from src.models.metrics import count_dict, epoch_metrics, step_stats


def _batch(lengths, t_max, grid=10, seed=0):
    g = torch.Generator().manual_seed(seed)
    b = len(lengths)
    action = torch.randint(0, 4, (b, t_max), generator=g)
    place = torch.randint(0, grid, (b, t_max, 2), generator=g)
    mask = torch.arange(t_max)[None] < torch.tensor(lengths)[:, None]
    action[~mask] = -1
    place_mask = action == 2
    place[~place_mask] = -1
    return {"action": action, "place": place, "mask": mask, "place_mask": place_mask}


def test_padding_is_masked_out_of_loss_and_accuracy():
    torch.manual_seed(0)
    lengths, t_max, grid = [5, 9, 3], 9, 10
    batch = _batch(lengths, t_max, grid)
    logits = (torch.randn(3, t_max, 4), torch.randn(3, t_max, grid), torch.randn(3, t_max, grid))
    # Make every real step right and every padded step garbage: if padding counted, acc < 1.
    for i, n in enumerate(lengths):
        for t in range(n):
            logits[0][i, t] = -10.0
            logits[0][i, t, batch["action"][i, t]] = 10.0
            if batch["place_mask"][i, t]:
                for head, col in ((logits[1], 0), (logits[2], 1)):
                    head[i, t] = -10.0
                    head[i, t, batch["place"][i, t, col]] = 10.0
    _, _, vec = step_stats(*logits, batch)
    m, counts = epoch_metrics(vec), count_dict(vec)
    assert m["action_acc"] == 1.0 and m["arg_acc"] == 1.0 and m["seq_acc"] == 1.0
    assert int(counts["steps"]) == sum(lengths)

    # The same sequences one by one, unpadded, give the same summed losses.
    total = {"action_loss_sum": 0.0, "arg_loss_sum": 0.0}
    for i, n in enumerate(lengths):
        one = {k: v[i : i + 1, :n] for k, v in batch.items()}
        c = count_dict(step_stats(logits[0][i : i + 1, :n], logits[1][i : i + 1, :n], logits[2][i : i + 1, :n], one)[2])
        for k in total:
            total[k] += float(c[k])
    assert abs(total["action_loss_sum"] - float(counts["action_loss_sum"])) < 1e-4
    assert abs(total["arg_loss_sum"] - float(counts["arg_loss_sum"])) < 1e-4


def test_wrong_step_fails_its_sequence_only():
    batch = _batch([4, 4], 4)
    batch["action"][:] = 0
    batch["place_mask"][:] = False
    batch["place"][:] = -1
    logits = torch.zeros(2, 4, 4)
    logits[..., 0] = 1.0
    logits[1, 2, 0], logits[1, 2, 3] = 0.0, 5.0  # one wrong action in sequence 1
    m = epoch_metrics(step_stats(logits, torch.zeros(2, 4, 10), torch.zeros(2, 4, 10), batch)[2])
    assert m["action_acc"] == 7 / 8 and m["seq_acc"] == 0.5
