"""Real train.py runs: the 150-epoch paper recipe and the fast recipe, with time to val/action_acc >= 0.973."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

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


# The closed-loop conditions a recipe is scored on: the paper's failure model, and the held-out
# profiles of eval/failures, each as `evaluate.py` overrides.
CONDITIONS = (
    ("paper model, failure_p 0.2", ["eval/failures=paper", "eval.failure_p=0.2"], "goal >= 0.999"),
    ("paper model, failure_p 0.5", ["eval/failures=paper", "eval.failure_p=0.5"], ""),
    ("wide, failure_p 0.2", ["eval/failures=wide", "eval.failure_p=0.2"], "floor 0.999"),
    ("wide, failure_p 0.5", ["eval/failures=wide", "eval.failure_p=0.5"], "floor 0.995"),
    (
        "wide + disturb_p 0.1 + disturb_goal_p 0.05, failure_p 0.2",
        ["eval/failures=wide", "eval.failure_p=0.2", "eval.disturb_p=0.1", "eval.failures.disturb_goal_p=0.05"],
        "floor 0.99",
    ),
    ("adversarial, failure_p 0.2", ["eval/failures=adversarial", "eval.failure_p=0.2"], "report"),
)


def closed_loop_rows(record: Recorder, group: str, exp: str, checkpoint: str, tracking_uri: str) -> None:
    """Success of the run's selected checkpoint over 10,000 batched grid episodes in each of `CONDITIONS`, run as
    a user runs it (`evaluate.py`), with its 95% Wilson interval and the expert's rate on the same episodes."""
    import json
    import tempfile

    for label, overrides, goal in CONDITIONS:
        with tempfile.TemporaryDirectory() as out:
            proc = subprocess.run(
                [
                    sys.executable,
                    "evaluate.py",
                    f"checkpoint={checkpoint}",
                    "eval.batched=true",
                    "eval.episodes=10000",
                    "eval.baselines=[expert]",
                    *overrides,
                    f"logger.tracking_uri={tracking_uri}",
                    "logger.experiment_name=bench",
                    f"hydra.run.dir={out}",
                ],
                cwd=REPO_ROOT,
                capture_output=True,
                text=True,
            )
            if proc.returncode != 0:
                record(group, f"experiment={exp}: {label}", "FAILED", proc.stderr.strip().splitlines()[-1][:80])
                continue
            summary = json.loads((Path(out) / "summary.json").read_text())
        s = summary["lstm"]
        record(
            group,
            f"experiment={exp}: closed loop, {label}",
            f"{s['success_rate']:.4f}",
            f"[{s['success_ci_low']:.4f}, {s['success_ci_high']:.4f}]; expert {summary['expert']['success_rate']:.4f};"
            " 10,000 batched episodes" + (f"; {goal}" if goal else ""),
        )
