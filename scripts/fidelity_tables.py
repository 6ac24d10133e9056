"""The tables of docs/fidelity.md, read from the MLflow store that `scripts/fidelity.sh` filled.

    python scripts/fidelity_tables.py [--tracking-uri sqlite:///mlruns/mlflow.db]

Per training run (by MLflow run name): the best epoch's val accuracies, the selected checkpoint's test and
long accuracies, and each grid evaluation of it (10,000 batched episodes) by condition.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from mlflow.tracking import MlflowClient

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from src.tracking.figures import history  # noqa: E402
from src.tracking.store import DEFAULT_TRACKING_URI  # noqa: E402

HEADS = [
    ("discrete", "classification"),
    ("continuous", "classification"),
    ("continuous", "regression"),
    ("discrete", "regression"),
]
SIGNAL = ["fast-signal-off", "fast-signal-on", "fast-disturb-signal-off", "fast-disturb-signal-on"]


def best(client, run_id: str, key: str) -> float | None:
    _, values = history(client, run_id, key)
    return max(values) if values else None


def training_run(client, exp_id: str, name: str):
    runs = client.search_runs(
        [exp_id],
        f"tags.`mlflow.runName` = '{name}' and attributes.status = 'FINISHED'",
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    return runs[0] if runs else None


def evaluations(client, exp_id: str, run_id: str) -> dict[tuple[str, str], object]:
    """(failure_p, disturb_p) -> the newest grid evaluation of this training run (arm runs left out)."""
    out = {}
    query = f"tags.run_type = 'eval' and tags.env = 'grid' and tags.training_run_id = '{run_id}'"
    for r in client.search_runs([exp_id], query, order_by=["attributes.start_time DESC"]):
        key = (r.data.params.get("eval.failure_p"), r.data.params.get("eval.disturb_p"))
        out.setdefault(key, r)
    return out


def success(ev) -> str:
    if ev is None:
        return "—"
    m = ev.data.metrics
    return f"{m['lstm/success_rate']:.4f} [{m['lstm/success_ci_low']:.4f}, {m['lstm/success_ci_high']:.4f}]"


def f4(v) -> str:
    return "—" if v is None else f"{v:.4f}"


def accuracy_cells(client, r) -> list[str]:
    m = r.data.metrics
    return [
        f4(best(client, r.info.run_id, "val/action_acc")),
        f4(best(client, r.info.run_id, "val/arg_acc")),
        f4(m.get("test/action_acc")),
        f4(m.get("test/arg_acc")),
        f4(m.get("long/action_acc")),
        f4(m.get("long/arg_acc")),
    ]


def heads_table(client, exp_id: str, recipe: str) -> list[str]:
    lines = [
        f"| `{recipe}`: encoding + arg head | val action | val arg | test action | test arg | long action | "
        "long arg | closed loop, failure_p 0.2 | fit | run |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = [(f"{enc} + {head}", f"{recipe}-{enc}-{head}") for enc, head in HEADS]
    rows += [
        (f"{enc} + regression, arg_loss_weight 50", f"{recipe}-{enc}-regression-w50")
        for enc in ("continuous", "discrete")
    ]
    for label, name in rows:
        if name == "paper-discrete-classification":
            name = "paper-seed0"
        r = training_run(client, exp_id, name)
        if r is None:
            continue
        ev = evaluations(client, exp_id, r.info.run_id).get(("0.2", "0.0"))
        wall = r.data.metrics.get("time/fit_seconds", 0) / 60
        lines.append(
            f"| {label} | "
            + " | ".join(accuracy_cells(client, r))
            + f" | {success(ev)} | {wall:.1f} min | `{r.info.run_id[:8]}` ({name}) |"
        )
    return lines


def seeds_table(client, exp_id: str) -> list[str]:
    keys = ["val/action_acc", "val/arg_acc", "test/action_acc", "test/arg_acc", "long/action_acc", "long/arg_acc"]
    lines = [
        "| recipe | seed | val action | val arg | test action | test arg | long action | long arg | "
        "closed loop, failure_p 0.2 | run |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    summary = []
    for recipe, prefix in (("paper", "paper-seed"), ("paper_keras", "paper-keras-seed")):
        cols: dict[str, list[float]] = {k: [] for k in [*keys, "success"]}
        for seed in range(3):
            r = training_run(client, exp_id, f"{prefix}{seed}")
            if r is None:
                continue
            ev = evaluations(client, exp_id, r.info.run_id).get(("0.2", "0.0"))
            lines.append(
                f"| {recipe} | {seed} | "
                + " | ".join(accuracy_cells(client, r))
                + f" | {success(ev)} | `{r.info.run_id[:8]}` |"
            )
            for k in keys:
                v = best(client, r.info.run_id, k) if k.startswith("val/") else r.data.metrics.get(k)
                if v is not None:
                    cols[k].append(v)
            if ev is not None:
                cols["success"].append(ev.data.metrics["lstm/success_rate"])
        if all(len(v) >= 2 for v in cols.values()):
            summary.append(
                f"| {recipe} | mean ± sd | "
                + " | ".join(
                    f"{statistics.mean(cols[k]):.4f} ± {statistics.stdev(cols[k]):.4f}" for k in [*keys, "success"]
                )
                + " | |"
            )
    return lines + summary


ABLATION = [
    ("experiment=paper (PyTorch defaults)", "paper-seed0"),
    ("+ Keras initialisers only", "paper-keras-init-only"),
    ("+ equal-weight loss sum only", "paper-keras-loss-only"),
    ("+ Adam eps 1e-7 only", "paper-keras-eps-only"),
    ("experiment=paper_keras (all three)", "paper-keras-seed0"),
]


def ablation_table(client, exp_id: str) -> list[str]:
    lines = [
        "| seed 0 | val action | val arg | test action | test arg | long action | long arg "
        "| closed loop, failure_p 0.2 "
        "| run |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, name in ABLATION:
        r = training_run(client, exp_id, name)
        if r is None:
            continue
        ev = evaluations(client, exp_id, r.info.run_id).get(("0.2", "0.0"))
        lines.append(
            f"| {label} | " + " | ".join(accuracy_cells(client, r)) + f" | {success(ev)} | `{r.info.run_id[:8]}` |"
        )
    return lines


def signal_table(client, exp_id: str) -> list[str]:
    conds = [("0.2", "0.0"), ("0.5", "0.0"), ("0.2", "0.1")]
    lines = [
        "| training run | failure signal | trained with disturb_p | val action | "
        + " | ".join(f"closed loop, failure_p {f}, disturb_p {d}" for f, d in conds)
        + " | run |",
        "|---|---|---|---|" + "---|" * len(conds) + "---|",
    ]
    for name in SIGNAL:
        r = training_run(client, exp_id, name)
        if r is None:
            continue
        evs = evaluations(client, exp_id, r.info.run_id)
        on = r.data.params.get("encoding/failure_signal", "False")
        lines.append(
            f"| {name} | {on} | {r.data.params.get('data/disturb_p')} | "
            f"{f4(best(client, r.info.run_id, 'val/action_acc'))} | "
            + " | ".join(success(evs.get(c)) for c in conds)
            + f" | `{r.info.run_id[:8]}` |"
        )
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tracking-uri", default=DEFAULT_TRACKING_URI)
    p.add_argument("--experiment", default="swap-cubes")
    args = p.parse_args(argv)
    client = MlflowClient(args.tracking_uri)
    exp = client.get_experiment_by_name(args.experiment)
    if exp is None:
        print(f"error: no MLflow experiment {args.experiment!r} at {args.tracking_uri}", file=sys.stderr)
        return 2
    for title, lines in (
        ("heads, paper recipe", heads_table(client, exp.experiment_id, "paper")),
        ("heads, fast recipe", heads_table(client, exp.experiment_id, "fast")),
        ("paper vs paper_keras", seeds_table(client, exp.experiment_id)),
        ("keras ablation", ablation_table(client, exp.experiment_id)),
        ("failure signal", signal_table(client, exp.experiment_id)),
    ):
        print(f"### {title}\n")
        print("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
