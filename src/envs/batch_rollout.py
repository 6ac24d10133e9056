"""Closed-loop grid rollouts of many episodes as one batch (`src.data.batch_world`).

The sequential evaluator (`src.evaluation.evaluate_policy`) steps one episode and one decision at
a time, which caps it at a few hundred LSTM episodes per second. Here the world and the network
step all N episodes together: one matrix product per layer per step instead of N matvecs.

Batch policies follow a batched form of the planner contract: ``reset(n)`` starts n episodes,
``act(obs [N, 7]) -> (action [N], place [N, 2])`` decides for the episodes still running, and
``keep(mask [N])`` drops the rows of the episodes that have ended. The episodes are drawn from
``np.random.default_rng(seed)`` as a batch, so they are not those of `evaluate_policy` for the
same seed: the two agree in distribution, not episode by episode.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from src.data import batch_world as bw
from src.data import world
from src.data.world import FailureModel
from src.evaluation import wilson_interval
from src.planner import Planner

OUTCOMES = ("success", "premature_end", "timeout")


class BatchPlanner:
    """A `Planner`'s network and encoder, stepping N episodes at once.

    A batch step goes through the network itself (``nn.LSTM`` under ``torch.inference_mode``,
    carrying its state): for thousands of rows its fused kernels beat `SingleStep`'s NumPy,
    which wins only for one row (see docs/benchmarks.md).
    """

    def __init__(self, planner: Planner):
        self.net, self.encoder, self.grid_size = planner.net, planner.encoder, planner.grid_size
        self.state = None

    def reset(self, n: int) -> None:
        self.state = None  # zeros, as `Planner.reset`

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.inference_mode():
            x = self.encoder.encode(torch.from_numpy(obs.astype(np.int64))).unsqueeze(1)  # [N, 1, F]
            a_logits, x_logits, y_logits, self.state = self.net(x, self.state)
            place = torch.stack([x_logits[:, 0].argmax(1), y_logits[:, 0].argmax(1)], dim=1)
            return a_logits[:, 0].argmax(1).numpy(), place.numpy()

    def keep(self, mask: np.ndarray) -> None:
        rows = torch.from_numpy(mask)
        # nn.LSTM state is (h, c), nn.GRU state is h; both [layers, N, H].
        self.state = tuple(t[:, rows] for t in self.state) if isinstance(self.state, tuple) else self.state[:, rows]


class BatchExpert:
    """`ExpertPolicy` for N episodes: the start cells from the first observation and the last pick
    are all it remembers beyond each observation."""

    def __init__(self, grid_size: int = 10):
        self.grid_size = grid_size

    def reset(self, n: int) -> None:
        self.a0 = self.b0 = None
        self.last_pick = np.full(n, world.NONE)

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = self.grid_size
        a, b, t = obs[:, 0] * g + obs[:, 1], obs[:, 2] * g + obs[:, 3], obs[:, 5] * g + obs[:, 6]
        if self.a0 is None:
            self.a0, self.b0 = a.copy(), b.copy()
        held = np.where(obs[:, 4] == 1, self.last_pick, world.NONE)
        state = bw.BatchState(g, a, b, t, self.a0, self.b0, held)
        action, place = bw.expert_actions(state)
        picks = (action == world.PICK_A) | (action == world.PICK_B)
        self.last_pick = np.where(picks, np.where(action == world.PICK_A, world.CUBE_A, world.CUBE_B), self.last_pick)
        return action, state.xy(place)

    def keep(self, mask: np.ndarray) -> None:
        self.a0, self.b0, self.last_pick = self.a0[mask], self.b0[mask], self.last_pick[mask]


def rollout_batch(policy, episodes: int, failures: FailureModel, grid_size: int = 10, max_steps: int = 100,
                  seed: int = 0) -> dict[str, np.ndarray | float]:  # fmt: skip
    """Run ``policy`` in ``episodes`` grid episodes at once until each says End or uses ``max_steps``.

    Returns per-episode arrays [N]: success (bool), outcome (index into `OUTCOMES`), steps,
    pick_slip, misplace, invalid, disturbances; and wall_s, the seconds the loop took.
    """
    rng = np.random.default_rng(seed)
    s = bw.sample_initial_states(episodes, grid_size, rng)
    out = {k: np.zeros(episodes, dtype=np.int64) for k in ("steps", "pick_slip", "misplace", "invalid", "disturbances")}
    outcome = np.full(episodes, OUTCOMES.index("timeout"))
    live = np.arange(episodes)
    t0 = time.perf_counter()
    policy.reset(episodes)
    for step in range(1, max_steps + 1):
        action, place = policy.act(s.observation())
        u = rng.random((5, len(live)))
        s, event = bw.apply_actions(s, action, place, failures, u[0], u[1])
        out["steps"][live] = step
        for code, key in ((bw.PICK_SLIP, "pick_slip"), (bw.MISPLACE, "misplace"), (bw.INVALID, "invalid")):
            out[key][live] += event == code
        ended = action == world.END
        outcome[live[ended]] = np.where(
            s.is_swapped()[ended], OUTCOMES.index("success"), OUTCOMES.index("premature_end")
        )
        go = ~ended
        if not go.any():
            break
        s, live = s.take(go), live[go]
        policy.keep(go)
        s, moved = bw.disturb(s, failures.disturb_p, u[2][go], u[3][go], u[4][go])
        out["disturbances"][live] += moved
    wall = time.perf_counter() - t0
    return {**out, "outcome": outcome, "success": outcome == OUTCOMES.index("success"), "wall_s": wall}


def summarize_batch(r: dict) -> dict:
    """The headline keys of `src.evaluation.summarize` from a `rollout_batch` result."""
    n, wins = len(r["success"]), int(r["success"].sum())
    lo, hi = wilson_interval(wins, n)
    summary = {
        "episodes": n,
        "success_rate": wins / n if n else 0.0,
        "success_ci_low": lo,
        "success_ci_high": hi,
        "steps_mean": float(r["steps"].mean()),
        "steps_median": float(np.median(r["steps"])),
        "premature_end_rate": float((r["outcome"] == OUTCOMES.index("premature_end")).mean()),
        "timeout_rate": float((r["outcome"] == OUTCOMES.index("timeout")).mean()),
        "invalid_decisions": int(r["invalid"].sum()),
        "disturbances": int(r["disturbances"].sum()),
        "episodes_per_s": n / r["wall_s"],
        "decisions_per_s": float(r["steps"].sum()) / r["wall_s"],
    }
    for kind in (world.PICK_SLIP, world.MISPLACE):
        summary[f"injected_{kind}"] = int(r[kind].sum())
        summary[f"recovered_{kind}"] = int(r[kind][r["success"]].sum())
    return summary
