"""One summary format for every evaluation: from `rollout_episode` dicts (any env) or a `rollout_batch` result.

Both give the headline keys (success with its 95% interval, steps, outcome rates, injected and recovered
failures per kind, invalid decisions, disturbances) and, for the failed episodes, where they first left the
expert's path (``failure_contexts``: after which event; ``failure_steps``) and how they ended
(``failure_reasons``). Episode summaries add decision latency; the arm adds physical failures and wall seconds
per primitive; batched ones add throughput.
"""

from __future__ import annotations

import math
import statistics
from collections import Counter

import numpy as np

from src.evaluation.rollout import CONTEXTS, OUTCOMES
from src.task.events import INJECTED_FAILURES


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval for a success rate (sane at 0 and 1, unlike the normal one)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # At p = 0 or 1 the bound equals p in exact arithmetic; rounding can put it a hair on the wrong side.
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


def _headline(n: int, wins: int, steps: np.ndarray, outcomes: list[str] | np.ndarray) -> dict:
    lo, hi = wilson_interval(wins, n)
    outcomes = np.asarray(outcomes)
    return {
        "episodes": n,
        "success_rate": wins / n if n else 0.0,
        "success_ci_low": lo,
        "success_ci_high": hi,
        "steps_mean": float(steps.mean()) if n else 0.0,
        "steps_median": float(np.median(steps)) if n else 0.0,
        **{f"{o}_rate": float((outcomes == o).sum()) / max(n, 1) for o in OUTCOMES[1:]},
    }


def summarize_episodes(episodes: list[dict], latencies_ns: np.ndarray) -> dict:
    """The summary of `rollout_episode` results (``latencies_ns``: every decision's, all episodes)."""
    n = len(episodes)
    wins = sum(e["success"] for e in episodes)
    summary = _headline(n, wins, np.array([e["steps"] for e in episodes]), [e["outcome"] for e in episodes])
    summary.update(
        invalid_decisions=int(sum(e["invalid"] for e in episodes)),
        disturbances=int(sum(e["disturbances"] for e in episodes)),
        latency_median_us=float(np.median(latencies_ns) / 1e3) if len(latencies_ns) else 0.0,
        latency_p99_us=float(np.percentile(latencies_ns, 99) / 1e3) if len(latencies_ns) else 0.0,
    )
    for kind in INJECTED_FAILURES:
        summary[f"injected_{kind.label}"] = int(sum(e["injected"][kind.label] for e in episodes))
        summary[f"recovered_{kind.label}"] = int(sum(e["injected"][kind.label] for e in episodes if e["success"]))
    if episodes and "n_cubes" in episodes[0]:
        summary.update(
            _task_extras(
                np.array([e["n_cubes"] for e in episodes]),
                np.array(["+".join(str(c) for c in e["cycle_type"]) for e in episodes]),
                np.array([e["min_moves"] for e in episodes]),
                np.array([e["moves"] for e in episodes]),
                np.array([e["success"] for e in episodes], dtype=bool),
            )
        )
    deviations = [e["first_deviation"] for e in episodes if not e["success"] and e.get("first_deviation")]
    summary["failure_contexts"] = _count(d["after"] for d in deviations)
    summary["failure_steps"] = _count(str(d["step"]) for d in deviations)
    summary["failure_reasons"] = _count(e["abort"] or e["outcome"] for e in episodes if not e["success"])
    if any("primitive_wall_s" in e for e in episodes):
        summary.update(_arm_extras(episodes))
    return summary


def _arm_extras(episodes: list[dict]) -> dict:
    """Physical failures and timings: what only a simulated arm has."""
    walls = [e["wall_s"] for e in episodes]
    sims = [e.get("sim_s", 0.0) for e in episodes]
    per_kind: dict[str, list[float]] = {}
    for e in episodes:
        for kind, times in e.get("primitive_wall_s", {}).items():
            per_kind.setdefault(kind, []).extend(times)
    extras = {
        "physical_failures": int(sum(e["physical_failures"] for e in episodes)),
        "recovered_physical_failures": int(sum(e["physical_failures"] for e in episodes if e["success"])),
        "primitives_per_episode": sum(len(t) for t in per_kind.values()) / max(len(episodes), 1),
        "wall_s_median": statistics.median(walls) if walls else 0.0,
        "sim_s_median": statistics.median(sims) if sims else 0.0,
        "real_time_factor": sum(sims) / sum(walls) if sum(walls) else 0.0,
    }
    for kind in ("pick", "place"):
        extras[f"{kind}_wall_s_median"] = statistics.median(per_kind[kind]) if per_kind.get(kind) else 0.0
    if any("perception" in e for e in episodes):  # the camera observer
        observed = [e for e in episodes if "perception" in e]
        extras.update(
            observations=int(sum(len(e["perception"]) for e in observed)),
            perception_errors=int(sum(e["perception_errors"] for e in observed)),
            reobservations=int(sum(e["reobservations"] for e in observed)),
            episodes_with_perception_errors=int(sum(e["perception_errors"] > 0 for e in observed)),
            unreadable_observations=int(sum("unread" in r for e in observed for r in e["perception"])),
        )
    return extras


def summarize_batch(r: dict) -> dict:
    """The summary of a `rollout_batch` result: the headline keys, plus throughput."""
    n, wins = len(r["success"]), int(r["success"].sum())
    summary = _headline(n, wins, r["steps"], np.asarray(OUTCOMES)[r["outcome"]])
    summary.update(
        invalid_decisions=int(r["invalid"].sum()),
        disturbances=int(r["disturbances"].sum()),
        episodes_per_s=n / r["wall_s"],
        decisions_per_s=float(r["steps"].sum()) / r["wall_s"],
    )
    for kind in INJECTED_FAILURES:
        summary[f"injected_{kind.label}"] = int(r[kind.label].sum())
        summary[f"recovered_{kind.label}"] = int(r[kind.label][r["success"]].sum())
    if "n_cubes" in r:
        summary.update(_task_extras(r["n_cubes"], r["cycle_type"], r["min_moves"], r["moves"], r["success"]))
    failed = ~r["success"]
    departed = failed & (r["deviation_step"] >= 0)
    summary["failure_contexts"] = _count(CONTEXTS[i] for i in r["deviation_after"][departed])
    summary["failure_steps"] = _count(str(i) for i in r["deviation_step"][departed])
    summary["failure_reasons"] = _count(OUTCOMES[i] for i in r["outcome"][failed])
    return summary


def _task_extras(n_cubes, cycle_types, min_moves, moves, success) -> dict:
    """A permute task's episodes: how many had each cube count and each cycle type (with their success rates),
    the fewest moves their goals needed, and the moves (Place decisions) the successful ones took over that."""
    by_type = {}
    for label in sorted(set(cycle_types.tolist()), key=lambda t: (-sum(map(int, t.split("+") if t else [])), t)):
        mine = cycle_types == label
        by_type[label or "none"] = {"episodes": int(mine.sum()), "success_rate": float(success[mine].mean())}
    excess = (moves - min_moves)[success]
    return {
        "n_cubes": {str(int(n)): int((n_cubes == n).sum()) for n in np.unique(n_cubes)},
        "cycle_types": by_type,
        "min_moves_mean": float(min_moves.mean()) if len(min_moves) else 0.0,
        "excess_moves_mean": float(excess.mean()) if len(excess) else 0.0,
    }


def _count(items) -> dict[str, int]:
    return dict(sorted(Counter(items).items(), key=lambda kv: -kv[1]))
