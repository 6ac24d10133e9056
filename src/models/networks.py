"""The planner network: a stacked recurrent core with three heads (action, place x, place y).

The action head is always a softmax classifier. The place heads are either classifiers over the
``grid_size`` cells (``arg_head="classification"``, the paper's discrete domain) or regressors of
each coordinate scaled to [0, 1] (``arg_head="regression"``, with ``encoding=continuous`` a reconstruction of the
paper's continuous model, Fig. 3: squared error, where Table I says cross-entropy).
"""

from __future__ import annotations

import torch
from torch import nn

from src.task.world import NUM_ACTIONS

CELLS = {"lstm": nn.LSTM, "gru": nn.GRU}
ARG_HEADS = ("classification", "regression")
INITS = ("torch", "keras")


class RecurrentNet(nn.Module):
    """``num_layers`` recurrent layers of ``hidden_size`` units, then three linear heads.

    The action head outputs logits; softmax/argmax is applied by the loss and the planner. The place
    heads output logits over cells (classification) or a sigmoid in [0, 1] per coordinate (regression);
    `place_cells` turns either into integer cells.

    ``init="keras"`` re-initialises the weights as Keras's LSTM/GRU/Dense layers do by default
    (glorot-uniform input kernels, orthogonal recurrent kernels, zero biases with forget-gate bias 1);
    ``"torch"`` keeps PyTorch's uniform(-1/sqrt(H), 1/sqrt(H)).
    """

    def __init__(
        self,
        input_size: int,
        grid_size: int,
        cell: str = "lstm",
        hidden_size: int = 50,
        num_layers: int = 3,
        dropout: float = 0.0,
        arg_head: str = "classification",
        init: str = "torch",
    ):
        super().__init__()
        if cell not in CELLS:
            raise ValueError(f"model.net.cell must be one of {sorted(CELLS)}, got {cell!r}")
        if arg_head not in ARG_HEADS:
            raise ValueError(f"model.arg_head must be one of {list(ARG_HEADS)}, got {arg_head!r}")
        if init not in INITS:
            raise ValueError(f"model.net.init must be one of {list(INITS)}, got {init!r}")
        self.cell, self.arg_head, self.grid_size = cell, arg_head, int(grid_size)
        self.rnn = CELLS[cell](input_size, hidden_size, num_layers, batch_first=True, dropout=dropout)
        place_out = grid_size if arg_head == "classification" else 1
        self.action_head = nn.Linear(hidden_size, NUM_ACTIONS)
        self.x_head = nn.Linear(hidden_size, place_out)
        self.y_head = nn.Linear(hidden_size, place_out)
        if init == "keras":
            keras_init_(self)

    def forward(self, x: torch.Tensor, state=None):
        """x: [B, T, input_size] -> (action [B, T, 4], px, py, state).

        px, py: logits [B, T, G] (classification) or values in [0, 1] of shape [B, T, 1] (regression).
        ``state`` is the recurrent state to start from (None: zeros) and the one returned is the
        state after the last step, so stepping one observation at a time equals a full pass.
        """
        h, state = self.rnn(x, state)
        # Heads applied in this order: the backward pass sums their gradients into h in reverse, and a
        # different order changes results in the last bits (tests/test_golden.py).
        action, px, py = self.action_head(h), self.x_head(h), self.y_head(h)
        if self.arg_head == "regression":
            px, py = torch.sigmoid(px), torch.sigmoid(py)
        return action, px, py, state

    def place_cells(self, px: torch.Tensor, py: torch.Tensor) -> torch.Tensor:
        """The place heads' outputs as integer cells [..., 2] (x, y)."""
        return torch.stack(
            (
                decode_coordinate(px, self.arg_head, self.grid_size),
                decode_coordinate(py, self.arg_head, self.grid_size),
            ),
            dim=-1,
        )


def decode_coordinate(out: torch.Tensor, arg_head: str, grid_size: int) -> torch.Tensor:
    """One place head's output [..., G] or [..., 1] as a cell index [...]: the argmax, or the nearest cell."""
    if arg_head == "classification":
        return out.argmax(-1)
    return (out[..., 0] * (grid_size - 1)).round().clamp(0, grid_size - 1).long()


def keras_init_(net: RecurrentNet) -> None:
    """Keras's default initialisers, in PyTorch's layout.

    Keras's input kernel is [in, 4H] and PyTorch's ``weight_ih`` its transpose, so glorot-uniform sees the
    same fan-in and fan-out; Keras makes the [H, 4H] recurrent kernel's rows orthonormal, which is
    ``weight_hh`` [4H, H] with orthonormal columns. Keras has one bias per gate; PyTorch adds two, so
    ``bias_hh`` is zero and ``bias_ih`` carries Keras's (``unit_forget_bias``: 1 on the LSTM forget gate,
    gate order i, f, g, o in both frameworks).
    """
    h = net.rnn.hidden_size
    with torch.no_grad():
        for name, p in net.rnn.named_parameters():
            if name.startswith("weight_ih"):
                nn.init.xavier_uniform_(p)
            elif name.startswith("weight_hh"):
                nn.init.orthogonal_(p)
            else:
                p.zero_()
                if net.cell == "lstm" and name.startswith("bias_ih"):
                    p[h : 2 * h] = 1.0
        for head in (net.action_head, net.x_head, net.y_head):
            nn.init.xavier_uniform_(head.weight)
            head.bias.zero_()
