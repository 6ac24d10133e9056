"""Real train.py runs: the 150-epoch paper recipe and the fast recipe, with time to val/action_acc >= 0.973."""

from __future__ import annotations

import subprocess
import sys
import time

from bench.common import Recorder
from src import REPO_ROOT

GROUPS = ("full runs",)


def run(record: Recorder) -> None:
    """Real runs through train.py: 150-epoch paper recipe and time to val/action_acc >= 0.973."""
    import re

    for exp in ("paper", "fast"):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "train.py", f"experiment={exp}", "callbacks.progress_bar=null",
                               "logger.experiment_name=bench", f"logger.run_name=bench-{exp}"],
                              cwd=REPO_ROOT, capture_output=True, text=True)  # fmt: skip
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            record("full runs", f"experiment={exp}", "FAILED", proc.stderr.strip().splitlines()[-1][:80])
            continue
        from mlflow.tracking import MlflowClient

        client = MlflowClient(f"sqlite:///{REPO_ROOT}/mlruns/mlflow.db")
        run = client.search_runs(
            [client.get_experiment_by_name("bench").experiment_id], order_by=["attributes.start_time DESC"]
        )[0]
        m = run.data.metrics
        record(
            "full runs",
            f"experiment={exp}: fit wall time",
            f"{m['time/fit_seconds'] / 60:.1f} min",
            f"whole command {wall / 60:.1f} min",
        )
        t = m.get("time/to_target_seconds")
        record(
            "full runs",
            f"experiment={exp}: wall s to val/action_acc >= 0.973",
            f"{t:.0f} s" if t else "not reached",
            re.sub(r"\s+", " ", run.info.run_id[:8]),
        )
