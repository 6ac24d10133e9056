"""The online planner: the contract a robot loop embeds (``reset()`` + ``act(obs)``).

    from src.policies.lstm import Planner
    planner = Planner.from_checkpoint("best.ckpt")   # CPU; or "runs:/<training run id>"
    planner.reset()                                    # new episode: clears the LSTM state
    d = planner.act({"cube_a": (3, 4), "cube_b": (7, 1), "gripper_full": False, "temp": (0, 9)})
    d.action, d.x, d.y                                 # "Place", 2, 5   (x, y are None off Place)

A checkpoint of a permute task (`task=permute`) takes N cubes and answers ``Pick`` with the cube's index:

    d = planner.act({"cubes": [(3, 4), (7, 1), (5, 5)], "goals": [(7, 1), (5, 5), (3, 4)], "temps": [(0, 9)],
                     "held": None, "last_report": "ok"})
    d.action, d.cube                                   # "Pick", 0

`act` steps the recurrent core by one observation and carries its state; it never re-runs the
history. Observations use integer cells; the checkpoint's encoder maps them.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import torch

from src.data.encoding import Encoder, SetEncoder
from src.models.networks import RecurrentNet, SetRecurrentNet
from src.policies.checkpoint import (
    CheckpointError,
    load_checkpoint,
    net_from_checkpoint,
    policy_spec,
    resolve_checkpoint,
)
from src.task import world
from src.task.decision import Decision
from src.task.observation import validate_cubes_observation, validate_observation
from src.task.spec import MAX_CUBES, MIN_CUBES, ObsLayout, TaskSpec


class RecurrentCore:
    """A stacked ``nn.LSTM`` / ``nn.GRU`` stepped one input at a time in NumPy, in float32 like the network.

    Per layer, input and recurrent weights are stacked into one matrix (one matvec on [x; h]) and LSTM gate rows are
    reordered to (i, f, o, g) so that one sigmoid covers three gates. State: a list of (h, c) per layer (LSTM) or h
    (GRU)."""

    def __init__(self, rnn, cell: str):
        self.cell, self.hidden = cell, rnn.hidden_size
        h = self.hidden
        self.layers = []
        for k in range(rnn.num_layers):
            w_ih, w_hh, b_ih, b_hh = (
                getattr(rnn, f"{name}_l{k}").detach().float().numpy()
                for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")
            )
            if cell == "lstm":
                order = np.r_[0 : 2 * h, 3 * h : 4 * h, 2 * h : 3 * h]  # i, f, g, o -> i, f, o, g
                self.layers.append((np.hstack([w_ih, w_hh])[order], (b_ih + b_hh)[order]))
            else:
                self.layers.append((w_ih, w_hh, b_ih, b_hh))

    def initial_state(self):
        zeros = np.zeros(self.hidden, dtype=np.float32)
        return [(zeros, zeros) if self.cell == "lstm" else zeros for _ in self.layers]

    def __call__(self, x: np.ndarray, state) -> tuple[np.ndarray, list]:
        """x: [input] -> (the last layer's output [hidden], new state)."""
        h3 = 3 * self.hidden
        new_state = []
        for layer, s in zip(self.layers, state, strict=True):
            if self.cell == "lstm":
                w, b = layer
                h, c = s
                gates = w @ np.concatenate([x, h]) + b
                ifo = 1.0 / (1.0 + np.exp(-gates[:h3]))
                c = ifo[self.hidden : 2 * self.hidden] * c + ifo[: self.hidden] * np.tanh(gates[h3:])
                x = ifo[2 * self.hidden :] * np.tanh(c)
                new_state.append((x, c))
            else:
                w_ih, w_hh, b_ih, b_hh = layer
                gi, gh = w_ih @ x + b_ih, w_hh @ s + b_hh
                hh = self.hidden
                rz = 1.0 / (1.0 + np.exp(-(gi[: 2 * hh] + gh[: 2 * hh])))
                n = np.tanh(gi[2 * hh :] + rz[:hh] * gh[2 * hh :])
                x = (1.0 - rz[hh:]) * n + rz[hh:] * s
                new_state.append(x)
        return x, new_state


def _weights(module) -> tuple[np.ndarray, np.ndarray]:
    return module.weight.detach().float().numpy(), module.bias.detach().float().numpy()


def _weights_t(module) -> tuple[np.ndarray, np.ndarray]:
    """A linear layer's weight transposed and contiguous (for ``x @ w``), and its bias."""
    return np.ascontiguousarray(module.weight.detach().float().numpy().T), module.bias.detach().float().numpy()


class SingleStep:
    """One recurrent step of a `RecurrentNet` in NumPy, for online decisions.

    A single observation through ``nn.LSTM`` costs hundreds of microseconds of framework overhead
    on CPU; the same arithmetic on the extracted weights costs tens. The math is the PyTorch cell's
    (`RecurrentCore`), in float32 like the network, so decisions match a full forward pass.
    """

    def __init__(self, net: RecurrentNet):
        self.core = RecurrentCore(net.rnn, net.cell)
        self.arg_head, self.grid_size = getattr(net, "arg_head", "classification"), net.grid_size
        heads = (net.action_head, net.x_head, net.y_head)
        self.heads = torch.cat([m.weight for m in heads]).detach().float().numpy()
        self.heads_b = torch.cat([m.bias for m in heads]).detach().float().numpy()
        self.splits = np.cumsum([m.out_features for m in heads[:2]])

    def place_cell(self, x_out: np.ndarray, y_out: np.ndarray) -> tuple[int, int]:
        """The place heads' raw outputs as a cell: the argmax of each, or (regression) the nearest cell to
        the sigmoid of each, as `RecurrentNet.place_cells` decodes them."""
        if self.arg_head == "classification":
            return int(x_out.argmax()), int(y_out.argmax())
        top = self.grid_size - 1
        # float32 sigmoid and round-half-to-even, as torch.sigmoid and torch.round in the network.
        values = (np.float32(1.0) / (np.float32(1.0) + np.exp(-np.concatenate([x_out, y_out])))) * np.float32(top)
        x, y = np.clip(np.round(values), 0, top).astype(int)
        return int(x), int(y)

    def initial_state(self):
        return self.core.initial_state()

    def __call__(self, x: np.ndarray, state) -> tuple[list[np.ndarray], list]:
        """x: [input_size] -> ([action, x, y] head outputs before any sigmoid, new state)."""
        h, new_state = self.core(x, state)
        logits = self.heads @ h + self.heads_b
        return np.split(logits, self.splits), new_state


def _normalise(x: np.ndarray, eps: np.float32) -> np.ndarray:
    """LayerNorm without its affine part (folded into the next linear layer: `_fold_norm`)."""
    inv = np.float32(1.0 / x.shape[-1])
    centred = x - np.add.reduce(x, axis=-1, keepdims=True) * inv
    var = np.add.reduce(centred * centred, axis=-1, keepdims=True) * inv
    return centred / np.sqrt(var + eps)


def _fold_norm(norm, weight_t: np.ndarray, bias: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.float32]:
    """A LayerNorm (weight w, bias b) and the linear layer after it (``x @ W + c``) as one affine map of the normalised
    input: ``(n * w + b) @ W + c = n @ (w W) + (b W + c)``."""
    w, b = (t.detach().float().numpy() for t in (norm.weight, norm.bias))
    return np.ascontiguousarray(w[:, None] * weight_t), (b @ weight_t + bias).astype(np.float32), np.float32(norm.eps)


def _log_softmax(x: np.ndarray) -> np.ndarray:
    shifted = x - np.maximum.reduce(x)  # ufunc reductions: ndarray.max and .sum add a Python layer per call
    return shifted - np.log(np.add.reduce(np.exp(shifted)))


class SetStep:
    """One step of a `SetRecurrentNet` in NumPy: the set encoder (pre-norm self-attention layers, as
    ``nn.TransformerEncoderLayer(norm_first=True)`` computes them), the `RecurrentCore` and the heads, in float32
    like the network, so that decisions match a full forward pass (tests/test_cubes_planner.py).

    A step over a few tokens is dozens of tiny array ops, so their count is its cost: the weights are kept
    transposed and contiguous (``x @ w``), each LayerNorm's affine part and the attention's scale folded into the
    linear layer after it, the attention's heads in one batched matmul, the reductions as ufunc reductions
    (``np.mean`` adds a Python layer per call), and the mask left out when every cube is present."""

    def __init__(self, net: SetRecurrentNet):
        self.sizes = (net.token_size, net.global_size, net.d_model, net.grid_size, net.n_temps)
        self.token = _weights_t(net.token_embed)
        self.glob = _weights_t(net.global_embed)
        self.layers = []
        for layer in net.encoder.layers:
            attn = layer.self_attn
            d, heads = attn.embed_dim, attn.num_heads
            w_in = attn.in_proj_weight.detach().float().numpy().T.copy()
            b_in = attn.in_proj_bias.detach().float().numpy().copy()
            scale = np.float32(1.0 / np.sqrt(d // heads))  # the attention's 1/sqrt(head size), folded into q
            w_in[:, :d] *= scale
            b_in[:d] *= scale
            self.layers.append(
                {
                    "heads": heads,
                    "in": _fold_norm(layer.norm1, w_in, b_in),
                    "out": _weights_t(attn.out_proj),
                    "ff1": _fold_norm(layer.norm2, *_weights_t(layer.linear1)),
                    "ff2": _weights_t(layer.linear2),
                }
            )
        self.core = RecurrentCore(net.rnn, net.cell)
        heads = (net.kind_head, net.query, net.target_head)  # all read h: one matvec, split after
        self.heads = np.vstack([_weights(m)[0] for m in heads]), np.concatenate([_weights(m)[1] for m in heads])
        self.head_splits = tuple(int(v) for v in np.cumsum([m.out_features for m in heads[:2]]))
        self.key = _weights_t(net.key)
        self.done = _weights_t(net.done) if net.done is not None else None
        self.scale = np.float32(1.0 / np.sqrt(net.d_model))

    def place_cell(self, x_out: np.ndarray, y_out: np.ndarray) -> tuple[int, int]:
        return int(x_out.argmax()), int(y_out.argmax())

    def initial_state(self):
        return self.core.initial_state()

    @staticmethod
    def _attend(seq: np.ndarray, mask: np.ndarray | None, layer: dict) -> np.ndarray:
        """Multi-head self-attention over the pre-norm ``seq`` [n, d]; ``mask`` [n] is 0 for a token that may be
        attended to, -inf for one that may not (None: every token may)."""
        n, d = seq.shape
        heads = layer["heads"]
        w, b, eps = layer["in"]
        qkv = (_normalise(seq, eps) @ w + b).reshape(n, 3, heads, d // heads).transpose(1, 2, 0, 3)  # [3, heads, n, hd]
        scores = qkv[0] @ qkv[1].transpose(0, 2, 1)
        if mask is not None:
            scores += mask
        scores = np.exp(scores - np.maximum.reduce(scores, axis=-1, keepdims=True))
        scores /= np.add.reduce(scores, axis=-1, keepdims=True)
        wo, bo = layer["out"]
        return (scores @ qkv[2]).transpose(1, 0, 2).reshape(n, d) @ wo + bo

    def __call__(self, x: np.ndarray, state) -> tuple[list[np.ndarray], list]:
        """x: [K tokens + global values] -> ([action log-probs, px, py], new state)."""
        token_size, global_size, d, g, n_temps = self.sizes
        k = (len(x) - global_size) // token_size
        tokens, glob = x[: k * token_size].reshape(k, token_size), x[k * token_size :]
        present, held = tokens[:, -1] > 0.5, tokens[:, -2]
        every = bool(present.all())  # the usual case: no mask, no zeroed tokens
        seq = np.empty((k + 1, d), dtype=np.float32)
        seq[0] = glob @ self.glob[0] + self.glob[1]
        seq[1:] = tokens @ self.token[0] + self.token[1]
        mask = None
        if not every:
            mask = np.zeros(k + 1, dtype=np.float32)
            mask[1:][~present] = -np.inf
        for layer in self.layers:
            seq = seq + self._attend(seq, mask, layer)
            w1, b1, eps = layer["ff1"]
            hidden = np.maximum(_normalise(seq, eps) @ w1 + b1, 0)
            seq = seq + hidden @ layer["ff2"][0] + layer["ff2"][1]
        cubes = seq[1:] if every else seq[1:] * present[:, None]
        count = np.float32(max(int(present.sum()), 1))
        h, new_state = self.core(np.concatenate([seq[0], held @ cubes, np.add.reduce(cubes, axis=0) / count]), state)
        out, (a, b) = self.heads[0] @ h + self.heads[1], self.head_splits
        kind, query, target = out[:a], out[a:b], out[b:]
        if self.done is not None:
            done = cubes @ self.done[0][:, 0] + self.done[1][0]
            kind[2] -= np.add.reduce(np.logaddexp(np.float32(0), -done)[present])  # + sum of log sigmoid(done)
        kind = _log_softmax(kind)
        scores = (cubes @ self.key[0] + self.key[1]) @ query * self.scale
        if every:
            pointer = _log_softmax(scores)
        else:
            pointer = np.full(k, -np.inf, dtype=np.float32)
            pointer[present] = _log_softmax(scores[present])
        ids = np.empty(k + 2, dtype=np.float32)
        picks = kind[0] + pointer
        ids[:2], ids[4:] = picks[:2], picks[2:]
        ids[world.PLACE], ids[world.END] = kind[1], kind[2]
        choice = np.exp(target - np.maximum.reduce(target))
        choice /= np.add.reduce(choice)
        cells = choice[0] * (held @ tokens[:, 2 * g : 4 * g]) + choice[1:] @ glob[: 2 * g * n_temps].reshape(
            n_temps, 2 * g
        )
        px, py = np.log(np.maximum(cells, np.float32(1e-12))).reshape(2, g)
        return [ids, px, py], new_state


class Planner:
    """A trained network as an online planner (one episode at a time).

    ``net`` maps [B, T, input_size] to three heads and a recurrent state; ``encoder`` maps an observation's
    integers to the network input. `act` runs one step through `SingleStep` (`SetStep` for the set network).
    ``task`` is the task it was trained on (`TaskSpec`; a checkpoint that records none is the swap's).
    """

    def __init__(self, net, encoder: Encoder, metadata: dict | None = None, task: TaskSpec | None = None):
        self.net = net.eval()
        self.encoder = encoder
        self.grid_size = encoder.grid_size
        self.metadata = metadata or {}
        self.task = task or TaskSpec()
        self._step = SetStep(self.net) if isinstance(net, SetRecurrentNet) else SingleStep(self.net)
        self.reset()

    @property
    def cube_range(self) -> tuple[int, int]:
        """The fewest and most cubes an observation may have: the swap's two; a set network's any task count; a
        slots network's at most its slots."""
        if self.task.is_swap:
            return 2, 2
        return MIN_CUBES, MAX_CUBES if isinstance(self.encoder, SetEncoder) else self.encoder.slots

    @classmethod
    def from_checkpoint(cls, ref: str | Path, encoding: str | None = None, tracking_uri: str | None = None) -> Planner:
        """Load a train.py checkpoint on CPU: a path, ``runs:/<run_id>``, ``models:/<name>/<version>`` or
        ``models:/<name>@<alias>`` from the MLflow store at ``tracking_uri``. ``encoding``, if given, must
        match the checkpoint's."""
        path = resolve_checkpoint(ref, tracking_uri)
        ckpt = load_checkpoint(path)
        net, encoder = net_from_checkpoint(ckpt)
        if encoding is not None and encoding != encoder.name:
            raise CheckpointError(
                f"checkpoint {str(ref)!r} was trained with encoding={encoder.name!r}, not the requested {encoding!r}"
            )
        meta = {k: v for k, v in policy_spec(ckpt).items() if k not in ("net",)}
        return cls(net, encoder, meta, TaskSpec.from_settings(meta.get("task")))

    def reset(self) -> None:
        """Start a new episode: forget the recurrent state (the start cells and goals too)."""
        self._state = self._step.initial_state()
        self._start: tuple[int, ...] | None = None
        self._goals: list | None = None

    @property
    def state(self) -> list:
        """The recurrent state after the last `act` (zeros after `reset`)."""
        return self._state

    def act(self, obs: dict) -> Decision:
        """Validate ``obs``, step the network once, and return the decision.

        A bad observation raises ValueError and leaves the recurrent state as it was.
        """
        x = self._encoded(obs)
        (action_logits, x_out, y_out), self._state = self._step(x, self._state)
        action = int(action_logits.argmax())
        place = self._step.place_cell(x_out, y_out) if action == world.PLACE else None
        return Decision.of_action(action, place, swap=self.task.is_swap)

    def _encoded(self, obs: dict) -> np.ndarray:
        """The network input of one observation, validated (and the episode's start cells or goals kept)."""
        with_report = self.encoder.failure_signal
        if self.task.is_swap:
            values = validate_observation(obs, self.grid_size, with_report=with_report)
            if self.encoder.start_cells:  # the first observation of an episode shows both cubes on their start cells
                if self._start is None:
                    self._start = values[:4]
                values = (*values, *self._start)
            return self.encoder.encode_one(values)
        values = validate_cubes_observation(obs, self.grid_size, self.task.n_temps, self.cube_range, with_report)
        goals = [tuple(c) for c in obs["goals"]]
        if self._goals is None:  # the first observation of an episode shows every cube on its start cell
            if sorted(goals) != sorted(tuple(c) for c in obs["cubes"]):
                raise ValueError(
                    f"observation's goals {goals} are not a permutation of the cubes' start cells "
                    f"{[tuple(c) for c in obs['cubes']]}; reset() before an episode, with every cube on its start"
                )
        elif goals != self._goals:
            raise ValueError(f"observation's goals {goals} changed within the episode (they were {self._goals})")
        n = len(goals)
        if not isinstance(self.encoder, SetEncoder) and n < self.encoder.slots:  # a slots network: pad its slots
            row = np.asarray(values, dtype=np.int64)
            base = ObsLayout(n, self.task.n_temps).widen(row[: len(row) - with_report], self.encoder.slots)
            values = tuple(np.concatenate([base, row[len(row) - with_report :]]).tolist())
        x = self.encoder.encode_one(values)
        self._goals = goals
        return x


class BatchPlanner:
    """A `Planner`'s network and encoder, stepping N episodes at once (a `BatchPolicy`).

    A batch step goes through the network itself (``nn.LSTM`` under ``torch.inference_mode``, carrying its
    state): for thousands of rows its fused kernels beat `SingleStep`'s NumPy, which wins only for one row
    (docs/benchmarks.md, "planner"). ``device`` (default: the CPU) is where the network and its state live;
    observations come in and decisions go out as NumPy arrays on the CPU either way.
    """

    def __init__(self, planner: Planner, device: str | torch.device | None = None):
        self.device = torch.device(device or "cpu")
        self.net = planner.net if self.device.type == "cpu" else copy.deepcopy(planner.net).to(self.device)
        self.encoder, self.grid_size, self.task = planner.encoder, planner.grid_size, planner.task
        self.state = self.start = None

    def reset(self, n: int) -> None:
        self.state = None  # zeros, as `Planner.reset`
        self.start = None  # the first observations' cells of A and B, for an encoder that reads them

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.encoder.start_cells:
            if self.start is None:
                self.start = obs[:, :4].copy()
            obs = np.concatenate([obs, self.start], axis=1)
        if not self.task.is_swap and not isinstance(self.encoder, SetEncoder):  # a slots network: pad its slots
            report = obs[:, -1:] if self.encoder.failure_signal else obs[:, :0]
            base = obs[:, : obs.shape[1] - report.shape[1]]
            layout = ObsLayout.of_width(base.shape[1], self.task.n_temps)
            obs = np.concatenate([layout.widen(base, self.encoder.slots), report], axis=1)
        with torch.inference_mode():
            x = self.encoder.encode(torch.from_numpy(obs.astype(np.int64)).to(self.device)).unsqueeze(1)  # [N, 1, F]
            a_logits, x_out, y_out, self.state = self.net(x, self.state)
            place = self.net.place_cells(x_out[:, 0], y_out[:, 0])
            return a_logits[:, 0].argmax(1).cpu().numpy(), place.cpu().numpy()

    def keep(self, mask: np.ndarray) -> None:
        if self.start is not None:
            self.start = self.start[mask]
        rows = torch.from_numpy(mask).to(self.device)
        # nn.LSTM state is (h, c), nn.GRU state is h; both [layers, N, H].
        self.state = tuple(t[:, rows] for t in self.state) if isinstance(self.state, tuple) else self.state[:, rows]
