"""The online planner: the contract a robot loop embeds (``reset()`` + ``act(obs)``).

    from src.planner import Planner
    planner = Planner.from_checkpoint("best.ckpt")   # CPU; needs nothing but the checkpoint
    planner.reset()                                    # new episode: clears the LSTM state
    d = planner.act({"cube_a": (3, 4), "cube_b": (7, 1), "gripper_full": False, "temp": (0, 9)})
    d.action, d.x, d.y                                 # "Place", 2, 5   (x, y are None off Place)

`act` steps the recurrent core by one observation and carries its state; it never re-runs the
history. Observations use integer cells; the checkpoint's encoder (discrete or continuous) maps them.
"""

from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from src.data import world
from src.data.encoding import Encoder, build_encoder
from src.models.networks import RecurrentPlanner

OBS_KEYS = ("cube_a", "cube_b", "gripper_full", "temp")
CELL_KEYS = ("cube_a", "cube_b", "temp")


class CheckpointError(ValueError):
    """A checkpoint that cannot serve as a planner (unreadable, foreign, or mismatching)."""


@dataclass(frozen=True)
class Decision:
    """One planner output. ``action`` is one of `world.ACTIONS`; ``x``/``y`` are set on Place only."""

    action: str
    x: int | None = None
    y: int | None = None

    @property
    def action_id(self) -> int:
        return world.ACTIONS.index(self.action)

    @property
    def place(self) -> tuple[int, int] | None:
        return None if self.x is None else (self.x, self.y)


def validate_observation(obs: Any, grid_size: int) -> tuple[int, ...]:
    """The observation as the 7 integers of `world.OBS_FIELDS`, or a ValueError naming the field."""
    if not isinstance(obs, dict):
        raise ValueError(f"observation must be a dict with keys {list(OBS_KEYS)}, got {type(obs).__name__}")
    missing = [k for k in OBS_KEYS if k not in obs]
    if missing:
        raise ValueError(f"observation is missing {missing}; required keys are {list(OBS_KEYS)}")
    extra = sorted(set(obs) - set(OBS_KEYS))
    if extra:
        raise ValueError(f"observation has unknown keys {extra}; allowed keys are {list(OBS_KEYS)}")
    cells = {}
    for key in CELL_KEYS:
        value = obs[key]
        if (
            not isinstance(value, tuple | list | np.ndarray)
            or len(value) != 2
            or not all(isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_) for v in value)
        ):
            raise ValueError(f"observation[{key!r}] must be a pair of ints (x, y), got {value!r}")
        x, y = int(value[0]), int(value[1])
        if not (0 <= x < grid_size and 0 <= y < grid_size):
            raise ValueError(f"observation[{key!r}]={value!r} is off the grid; x and y must be in [0, {grid_size - 1}]")
        cells[key] = (x, y)
    grip = obs["gripper_full"]
    if not isinstance(grip, bool | np.bool_):
        raise ValueError(f"observation['gripper_full'] must be a bool, got {grip!r}")
    if cells["cube_a"] == cells["cube_b"]:
        raise ValueError(f"observation puts cube_a and cube_b on one cell {cells['cube_a']}; they must differ")
    return (*cells["cube_a"], *cells["cube_b"], int(bool(grip)), *cells["temp"])


def observation_dict(state: world.WorldState) -> dict:
    """The planner observation of a world state (a held cube reports its last resting cell)."""
    return {"cube_a": state.a, "cube_b": state.b, "gripper_full": state.held != world.NONE, "temp": state.temp}


def load_planner_checkpoint(path: str | Path) -> dict:
    """The checkpoint dict, or a `CheckpointError` saying why it cannot be a planner checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError) as exc:
        raise CheckpointError(
            f"checkpoint {str(path)!r} could not be read (truncated or not a torch file): {type(exc).__name__}"
        ) from exc
    if not isinstance(ckpt, dict) or "planner" not in ckpt or "state_dict" not in ckpt:
        raise CheckpointError(
            f"checkpoint {str(path)!r} is not a planner checkpoint from train.py (no 'planner' entry)"
        )
    spec = ckpt["planner"]
    if not isinstance(spec, dict) or not {"encoder", "net"} <= set(spec):
        raise CheckpointError(f"checkpoint {str(path)!r} has an incomplete 'planner' entry; retrain with train.py")
    return ckpt


def net_from_checkpoint(ckpt: dict) -> tuple[RecurrentPlanner, Encoder]:
    spec = ckpt["planner"]
    net_kwargs = {k: v for k, v in spec["net"].items() if k not in ("target", "_target_")}
    net = RecurrentPlanner(**net_kwargs)
    state = {k.removeprefix("net."): v for k, v in ckpt["state_dict"].items() if k.startswith("net.")}
    try:
        net.load_state_dict(state)
    except RuntimeError as exc:
        raise CheckpointError(f"checkpoint weights do not match its network config: {exc}") from exc
    enc = spec["encoder"]
    return net.eval(), build_encoder(enc["name"], enc["grid_size"])


class SingleStep:
    """One recurrent step of a `RecurrentPlanner` in NumPy, for online decisions.

    A single observation through ``nn.LSTM`` costs hundreds of microseconds of framework overhead
    on CPU; the same arithmetic on the extracted weights costs tens. The math is the PyTorch cell's,
    in float32 like the network, so decisions match a full forward pass. Per layer, input and recurrent weights are
    stacked into one matrix (one matvec on [x; h]) and LSTM gate rows are reordered to (i, f, o, g)
    so that one sigmoid covers three gates. State: a list of (h, c) per layer (LSTM) or h (GRU).
    """

    def __init__(self, net: RecurrentPlanner):
        rnn = net.rnn
        self.cell, self.hidden = net.cell, rnn.hidden_size
        h = self.hidden
        self.layers = []
        for k in range(rnn.num_layers):
            w_ih, w_hh, b_ih, b_hh = (
                getattr(rnn, f"{name}_l{k}").detach().float().numpy()
                for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")
            )
            if self.cell == "lstm":
                order = np.r_[0 : 2 * h, 3 * h : 4 * h, 2 * h : 3 * h]  # i, f, g, o -> i, f, o, g
                self.layers.append((np.hstack([w_ih, w_hh])[order], (b_ih + b_hh)[order]))
            else:
                self.layers.append((w_ih, w_hh, b_ih, b_hh))
        heads = (net.action_head, net.x_head, net.y_head)
        self.heads = torch.cat([m.weight for m in heads]).detach().float().numpy()
        self.heads_b = torch.cat([m.bias for m in heads]).detach().float().numpy()
        self.splits = np.cumsum([m.out_features for m in heads[:2]])

    def initial_state(self):
        zeros = np.zeros(self.hidden, dtype=np.float32)
        return [(zeros, zeros) if self.cell == "lstm" else zeros for _ in self.layers]

    def __call__(self, x: np.ndarray, state) -> tuple[list[np.ndarray], list]:
        """x: [input_size] -> ([action, x, y] logits, new state)."""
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
        logits = self.heads @ x + self.heads_b
        return np.split(logits, self.splits), new_state


class Planner:
    """A trained network as an online planner (one episode at a time).

    ``net`` maps [B, T, input_size] to three logit heads and a recurrent state; ``encoder`` maps the
    7 observation integers to the network input. `act` runs one step through `SingleStep`.
    """

    def __init__(self, net: RecurrentPlanner, encoder: Encoder, metadata: dict | None = None):
        self.net = net.eval()
        self.encoder = encoder
        self.grid_size = encoder.grid_size
        self.metadata = metadata or {}
        self._step = SingleStep(self.net)
        self._state = self._step.initial_state()

    @classmethod
    def from_checkpoint(cls, path: str | Path, encoding: str | None = None) -> Planner:
        """Load a train.py checkpoint on CPU. ``encoding``, if given, must match the checkpoint's."""
        ckpt = load_planner_checkpoint(path)
        net, encoder = net_from_checkpoint(ckpt)
        if encoding is not None and encoding != encoder.name:
            raise CheckpointError(
                f"checkpoint {str(path)!r} was trained with encoding={encoder.name!r}, not the requested {encoding!r}"
            )
        meta = {k: v for k, v in ckpt["planner"].items() if k not in ("net",)}
        return cls(net, encoder, meta)

    def reset(self) -> None:
        """Start a new episode: forget the recurrent state."""
        self._state = self._step.initial_state()

    @property
    def state(self) -> list:
        """The recurrent state after the last `act` (zeros after `reset`)."""
        return self._state

    def act(self, obs: dict) -> Decision:
        """Validate ``obs``, step the network once, and return the decision.

        A bad observation raises ValueError and leaves the recurrent state as it was.
        """
        values = validate_observation(obs, self.grid_size)
        x = self.encoder.encode_one(values)
        (action_logits, x_logits, y_logits), self._state = self._step(x, self._state)
        action = int(action_logits.argmax())
        if action == world.PLACE:
            return Decision("Place", int(x_logits.argmax()), int(y_logits.argmax()))
        return Decision(world.ACTIONS[action])


class ExpertPolicy:
    """The generator's expert behind the same contract: the oracle baseline.

    It remembers the start cells from the first observation and which cube it picked last, which is
    all `world.expert_action` needs beyond the observation.
    """

    def __init__(self, grid_size: int = 10):
        self.grid_size = grid_size
        self.reset()

    def reset(self) -> None:
        self._starts = None
        self._last_pick = world.NONE

    def act(self, obs: dict) -> Decision:
        ax, ay, bx, by, grip, tx, ty = validate_observation(obs, self.grid_size)
        if self._starts is None:
            self._starts = ((ax, ay), (bx, by))
        held = self._last_pick if grip else world.NONE
        state = world.WorldState(self.grid_size, (ax, ay), (bx, by), (tx, ty), *self._starts, held=held)
        action, place = world.expert_action(state)
        if action in (world.PICK_A, world.PICK_B):
            self._last_pick = world.CUBE_A if action == world.PICK_A else world.CUBE_B
        if action == world.PLACE:
            return Decision("Place", *place)
        return Decision(world.ACTIONS[action])
