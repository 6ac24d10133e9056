"""Real train.py runs: the 150-epoch paper recipe and the fast recipe, with time to val/action_acc >= 0.973."""

from __future__ import annotations

import subprocess
import sys
import time

from bench.common import Recorder
from src import REPO_ROOT
from src.tracking.store import DEFAULT_TRACKING_URI

GROUPS = ("full runs",)


def run(record: Recorder) -> None:
    """Real runs through train.py: 150-epoch paper recipe and time to val/action_acc >= 0.973."""
    recipe_rows(record, "full runs", ("paper", "fast", "robust"))


def recipe_rows(record: Recorder, group: str, experiments: tuple[str, ...]) -> None:
    """For each ``experiment=<name>``, one train.py process timed whole; rows for its fit time, its time to
    val/action_acc >= 0.973 and, for recipes that select on rollouts, closed-loop grid success."""
    from mlflow.tracking import MlflowClient

    for exp in experiments:
        t0 = time.perf_counter()
        proc = subprocess.run(
            [
                sys.executable,
                "train.py",
                f"experiment={exp}",
                "callbacks.progress_bar=null",
                "logger.experiment_name=bench",
                f"logger.run_name=bench-{exp}",
            ],
            cwd=REPO_ROOT,
            capture_output=True,
            text=True,
        )
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            record(group, f"experiment={exp}", "FAILED", proc.stderr.strip().splitlines()[-1][:80])
            continue
        tracking_uri = DEFAULT_TRACKING_URI
        client = MlflowClient(tracking_uri)
        run = client.search_runs(
            [client.get_experiment_by_name("bench").experiment_id], order_by=["attributes.start_time DESC"]
        )[0]
        m, run_id = run.data.metrics, run.info.run_id
        record(
            group,
            f"experiment={exp}: whole train.py command",
            f"{wall / 60:.1f} min",
            f"fit {m['time/fit_seconds'] / 60:.1f} min; run {run_id[:8]}",
        )
        t = m.get("time/to_target_seconds")
        record(
            group,
            f"experiment={exp}: wall s to val/action_acc >= 0.973",
            f"{t:.0f} s" if t else "not reached",
            run_id[:8],
        )
        if "rollout/success_rate" in m:
            closed_loop_rows(record, group, exp, f"runs:/{run_id}", tracking_uri)


def closed_loop_rows(record: Recorder, group: str, exp: str, checkpoint: str, tracking_uri: str) -> None:
    """Success of the run's selected checkpoint over 10,000 batched grid episodes at failure_p 0.2 and 0.5."""
    from src.evaluation.evaluate import evaluate_batch
    from src.policies.lstm import BatchPlanner, Planner
    from src.task.world import FailureModel

    planner = Planner.from_checkpoint(checkpoint, tracking_uri=tracking_uri)
    for p in (0.2, 0.5):
        s = evaluate_batch(BatchPlanner(planner), 10_000, FailureModel(p, p), planner.grid_size, seed=0)
        record(
            group,
            f"experiment={exp}: closed-loop success, grid, failure_p {p}",
            f"{s['success_rate']:.4f}",
            "10,000 batched episodes; goal >= 0.999 at 0.2" if p == 0.2 else "10,000 batched episodes",
        )
