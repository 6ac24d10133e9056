"""The planner network: a stacked recurrent core with three softmax heads (action, place x, y)."""

from __future__ import annotations

import torch
from torch import nn

from src.task.world import NUM_ACTIONS

CELLS = {"lstm": nn.LSTM, "gru": nn.GRU}


class RecurrentNet(nn.Module):
    """``num_layers`` recurrent layers of ``hidden_size`` units, then three linear heads.

    The heads output logits; softmax/argmax is applied by the loss and the planner.
    """

    def __init__(
        self,
        input_size: int,
        grid_size: int,
        cell: str = "lstm",
        hidden_size: int = 50,
        num_layers: int = 3,
        dropout: float = 0.0,
    ):
        super().__init__()
        if cell not in CELLS:
            raise ValueError(f"model.net.cell must be one of {sorted(CELLS)}, got {cell!r}")
        self.cell = cell
        self.rnn = CELLS[cell](input_size, hidden_size, num_layers, batch_first=True, dropout=dropout)
        self.action_head = nn.Linear(hidden_size, NUM_ACTIONS)
        self.x_head = nn.Linear(hidden_size, grid_size)
        self.y_head = nn.Linear(hidden_size, grid_size)

    def forward(self, x: torch.Tensor, state=None):
        """x: [B, T, input_size] -> (action [B, T, 4], px [B, T, G], py [B, T, G]) logits, state.

        ``state`` is the recurrent state to start from (None: zeros) and the one returned is the
        state after the last step, so stepping one observation at a time equals a full pass.
        """
        h, state = self.rnn(x, state)
        return self.action_head(h), self.x_head(h), self.y_head(h), state
