"""The planner networks: a stacked recurrent core with three heads (action, place x, place y).

`RecurrentNet` reads one flat vector per step (the swap's encodings, and a permute task's ``slots``). Its action
head is a softmax classifier over the action ids (the swap's four; a pick per cube slot, Place and End). The place
heads are either classifiers over the ``grid_size`` cells (``arg_head="classification"``, the paper's discrete
domain) or regressors of each coordinate scaled to [0, 1] (``arg_head="regression"``, with ``encoding=continuous`` a
reconstruction of the paper's continuous model, Fig. 3: squared error, where Table I says cross-entropy).

`SetRecurrentNet` reads one token per cube (``encoding=set``) through a set encoder (self-attention, no cube order)
into the same recurrent core, and chooses which cube to pick with a pointer over the tokens; it runs on any number
of cubes. Both give their action scores in the same id order, so one loss and one decoding serve both.
"""

from __future__ import annotations

import torch
from torch import nn

from src.task.world import END, NUM_ACTIONS, PLACE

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
        num_actions: int = NUM_ACTIONS,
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
        self.action_head = nn.Linear(hidden_size, num_actions)
        self.x_head = nn.Linear(hidden_size, place_out)
        self.y_head = nn.Linear(hidden_size, place_out)
        if init == "keras":
            keras_init_(self)

    def forward(self, x: torch.Tensor, state=None):
        """x: [B, T, input_size] -> (action [B, T, num_actions], px, py, state).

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


class SetRecurrentNet(nn.Module):
    """A set encoder over the cubes' tokens, the recurrent core, and a pointer head: a planner for any cube count.

    Each step's input is K tokens of ``token_size`` (``encoding=set``: a cube's cell and goal one-hot, its held
    bit, its present bit; K from the input's width) and ``global_size`` more values (the TEMP cells and the report).
    The tokens and a global token go through ``encoder_layers`` self-attention layers (``d_model`` wide, no
    positions: the cubes' order does not matter); the global token, the held cube's token and the mean of the cube
    tokens feed the recurrent core (``num_layers`` x ``hidden_size``, the paper's 3 x 50). Its output gives the
    kind of action (pick, place, end), a pointer over the present cubes for a pick, and the place cell. With
    ``end_gate``, End's score also needs every present cube's own token to score as done (see `heads`). The action
    scores come as log-probabilities in the action-id order (`src.task.world.pick_action`): log p(pick) + log p(cube
    | pick) per cube, log p(place), log p(end).
    """

    arg_head = "classification"

    def __init__(
        self,
        token_size: int,
        global_size: int,
        grid_size: int,
        cell: str = "lstm",
        hidden_size: int = 50,
        num_layers: int = 3,
        d_model: int = 64,
        heads: int = 4,
        encoder_layers: int = 2,
        dropout: float = 0.0,
        arg_head: str = "classification",
        init: str = "torch",
        end_gate: bool = False,
    ):
        super().__init__()
        if cell not in CELLS:
            raise ValueError(f"model.net.cell must be one of {sorted(CELLS)}, got {cell!r}")
        if not isinstance(end_gate, bool):
            raise ValueError(f"model.net.end_gate must be true or false, got {end_gate!r}")
        if arg_head != "classification":
            raise ValueError(f"model.arg_head must be classification for the set network, got {arg_head!r}")
        if init not in INITS:
            raise ValueError(f"model.net.init must be one of {list(INITS)}, got {init!r}")
        self.cell, self.grid_size = cell, int(grid_size)
        self.token_size, self.global_size, self.d_model = int(token_size), int(global_size), int(d_model)
        self.token_embed = nn.Linear(token_size, d_model)
        self.global_embed = nn.Linear(global_size, d_model)
        layer = nn.TransformerEncoderLayer(
            d_model, heads, dim_feedforward=2 * d_model, dropout=dropout, batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, encoder_layers, enable_nested_tensor=False)
        self.rnn = CELLS[cell](3 * d_model, hidden_size, num_layers, batch_first=True, dropout=dropout)
        self.kind_head = nn.Linear(hidden_size, 3)  # pick, place, end
        self.query = nn.Linear(hidden_size, d_model)
        self.key = nn.Linear(d_model, d_model)
        # Where a place goes: the held cube's goal, or one of the TEMP cells (the global values start with them).
        self.n_temps = (global_size - 3) // (2 * grid_size)
        self.target_head = nn.Linear(hidden_size, 1 + self.n_temps)
        # End's logit plus the sum over the present cubes of log sigmoid(done score of the cube's token): End can
        # win only where every cube's own token looks done, whatever the core remembers of the episode so far.
        self.done = nn.Linear(d_model, 1) if end_gate else None

    def slots_of(self, width: int) -> int:
        k, rest = divmod(width - self.global_size, self.token_size)
        if rest or k < 2:
            raise ValueError(f"an input of {width} values is not K tokens of {self.token_size} and {self.global_size}")
        return k

    def encode_set(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """x [..., F] -> (the recurrent core's input [..., 3 d_model], the cube tokens' outputs [..., K, d_model],
        present [..., K] bool, the place targets' cells one-hot [..., 1 + T, 2 grid_size])."""
        k = self.slots_of(x.shape[-1])
        lead = x.shape[:-1]
        tokens = x[..., : k * self.token_size].reshape(-1, k, self.token_size)
        glob = x[..., k * self.token_size :].reshape(-1, self.global_size)
        present = tokens[..., -1] > 0.5
        held = tokens[..., -2:-1]
        seq = torch.cat([self.global_embed(glob).unsqueeze(1), self.token_embed(tokens)], dim=1)
        # The global token is always there, so every row attends to something.
        pad = torch.cat([torch.zeros_like(present[:, :1]), ~present], dim=1)
        out = self.encoder(seq, src_key_padding_mask=pad)
        cubes = out[:, 1:] * present.unsqueeze(-1)
        mean = cubes.sum(1) / present.sum(1, keepdim=True).clamp(min=1)
        core_in = torch.cat([out[:, 0], (cubes * held).sum(1), mean], dim=-1)
        g2 = 2 * self.grid_size
        held_goal = (tokens[..., g2 : 2 * g2] * held).sum(1, keepdim=True)  # [R, 1, 2G]
        temps = glob[:, : self.n_temps * g2].reshape(-1, self.n_temps, g2)
        targets = torch.cat([held_goal, temps], dim=1)
        return (
            core_in.reshape(*lead, -1),
            cubes.reshape(*lead, k, -1),
            present.reshape(*lead, k),
            targets.reshape(*lead, 1 + self.n_temps, g2),
        )

    def forward(self, x: torch.Tensor, state=None):
        """x: [B, T, F] -> (action log-probabilities [B, T, K + 2], px, py log-probabilities [B, T, G], state).

        Steps with no cube at all (a dataset's padding past an episode's end, `ObsLayout.pad_value`) skip the set
        encoder: their core input is zeros, and nothing is scored on them."""
        k = self.slots_of(x.shape[-1])
        real = x[..., : k * self.token_size].reshape(*x.shape[:-1], k, self.token_size)[..., -1].amax(-1) > 0.5
        if bool(real.all()):
            core_in, cubes, present, targets = self.encode_set(x)
        else:
            rows = x[real]
            parts = self.encode_set(rows)
            core_in, cubes, present, targets = (
                rows.new_zeros((*x.shape[:-1], *part.shape[1:]), dtype=part.dtype).index_put((real,), part)
                for part in parts
            )
        h, state = self.rnn(core_in, state)
        return (*self.heads(h, cubes, present, targets), state)

    def heads(self, h: torch.Tensor, cubes: torch.Tensor, present: torch.Tensor, targets: torch.Tensor):
        """The core's output [..., H], the cube tokens [..., K, d] and the place targets [..., 1 + T, 2G] ->
        (action log-probs [..., K + 2], px, py log-probs [..., G])."""
        kind = self.kind_head(h)
        if self.done is not None:
            gate = (nn.functional.logsigmoid(self.done(cubes).squeeze(-1)) * present).sum(-1, keepdim=True)
            kind = torch.cat([kind[..., :2], kind[..., 2:] + gate], dim=-1)
        kind = torch.log_softmax(kind, dim=-1)
        scores = (self.key(cubes) * self.query(h).unsqueeze(-2)).sum(-1) / self.d_model**0.5
        # A large finite score for an absent cube, not -inf: a step with none stays finite (and unscored).
        pointer = torch.log_softmax(scores.masked_fill(~present, -1e9), dim=-1)
        picks = kind[..., :1] + pointer  # [..., K]
        k = picks.shape[-1]
        ids = torch.full((*picks.shape[:-1], k + 2), float("-inf"), dtype=picks.dtype, device=picks.device)
        ids[..., :2] = picks[..., :2]
        ids[..., 4:] = picks[..., 2:]
        ids[..., PLACE] = kind[..., 1]
        ids[..., END] = kind[..., 2]
        choice = torch.softmax(self.target_head(h), dim=-1).unsqueeze(-1)  # [..., 1 + T, 1]
        cells = (choice * targets).sum(-2)  # [..., 2G]: each coordinate's probability
        g = self.grid_size
        px, py = (torch.log(cells[..., i * g : (i + 1) * g].clamp(min=1e-12)) for i in (0, 1))
        return ids, px, py

    def place_cells(self, px: torch.Tensor, py: torch.Tensor) -> torch.Tensor:
        return torch.stack((px.argmax(-1), py.argmax(-1)), dim=-1)
