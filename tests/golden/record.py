"""Fixed-seed results that a refactor must keep bit for bit: ``python -m tests.golden.record [out.json]``.

It drives only the entry points (``train.py``, ``evaluate.py``), so it runs unchanged across a change of
layout. `tests/test_golden.py` reruns it and compares with ``tests/golden/expected.json``, recorded before
the architecture change (issue 11) at commit 4e425b5; the one value changed since is the expert's
Wilson upper bound at success 1.0, 0.9999999999999999 -> 1.0 (the rounding fix of issue 13). The training
run takes the default path, as train.py does.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
# Wall-clock figures differ on every run; everything else must not.
TIMING_KEYS = ("latency_median_us", "latency_p99_us", "episodes_per_s", "decisions_per_s")


def _run(script: str, tmp: Path, name: str, *overrides: str) -> None:
    cmd = [
        sys.executable,
        str(REPO / script),
        *overrides,
        f"hydra.run.dir={tmp / name}",
        f"paths.cache_dir={tmp / 'cache'}",
        f"paths.mlruns_dir={tmp / 'mlruns'}",
    ]
    subprocess.run(cmd, cwd=REPO, check=True, capture_output=True, text=True)


def _untimed(summary: dict) -> dict:
    return {
        policy: {k: v for k, v in s.items() if k not in TIMING_KEYS} if isinstance(s, dict) else s
        for policy, s in summary.items()
        if policy != "mlflow_run_id"
    }


def record(tmp: Path) -> dict:
    from mlflow.tracking import MlflowClient

    _run(
        "train.py",
        tmp,
        "train",
        "debug=tiny",
        "seed=3",
        "data.n_train=3000",
        "data.n_val=200",
        "trainer.max_epochs=6",
        "data.batch_size=16",
        "model.optimizer.lr=0.01",
        "logger.experiment_name=golden",
    )
    client = MlflowClient(f"sqlite:///{tmp / 'mlruns' / 'mlflow.db'}")
    exp = client.get_experiment_by_name("golden")
    (run,) = client.search_runs([exp.experiment_id])
    train = {
        k: [m.value for m in client.get_metric_history(run.info.run_id, k)]
        for k in sorted(run.data.metrics)
        if not k.startswith("time/")
    }
    ckpt = tmp / "train" / "checkpoints" / "best.ckpt"
    out = {"train": train}
    for name, extra in (("eval_grid", []), ("eval_grid_batched", ["eval.batched=true"])):
        _run(
            "evaluate.py",
            tmp,
            name,
            f"checkpoint={ckpt}",
            "eval.episodes=300",
            "eval.baselines=[expert]",
            "eval.seed=5",
            *extra,
        )
        out[name] = _untimed(json.loads((tmp / name / "summary.json").read_text()))
    return out


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as d:
        result = record(Path(d))
    text = json.dumps(result, indent=1, sort_keys=True)
    if len(sys.argv) > 1:
        Path(sys.argv[1]).write_text(text + "\n")
    else:
        print(text)
