"""Evaluation reports: ``summary.json``, ``summary.md`` and the sweep plots, the same for every env."""

from __future__ import annotations

import json
import os
from pathlib import Path

TABLE_COLUMNS = [
    "policy",
    "success_rate",
    "success_ci_low",
    "success_ci_high",
    "steps_mean",
    "premature_end_rate",
    "timeout_rate",
    "injected_pick_slip",
    "recovered_pick_slip",
    "injected_misplace",
    "recovered_misplace",
    "disturbances",
    "latency_median_us",
    "latency_p99_us",
]
# The arm's extra columns, shown when its summaries have them.
ARM_COLUMNS = [
    "aborted_rate",
    "physical_failures",
    "recovered_physical_failures",
    "primitives_per_episode",
    "pick_wall_s_median",
    "place_wall_s_median",
    "wall_s_median",
    "real_time_factor",
]
SWEEP_COLUMNS = ["success_rate", "success_ci_low", "success_ci_high", "steps_mean"]
NOT_POLICIES = ("condition", "sweeps", "mlflow_run_id")


def policy_rows(results: dict) -> list[dict]:
    return [{"policy": k, **v} for k, v in results.items() if k not in NOT_POLICIES]


def markdown_table(rows: list[dict], columns: list[str]) -> str:
    """A GitHub-flavoured markdown table of ``rows`` (dicts) restricted to ``columns``."""

    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4f}" if abs(v) < 10 else f"{v:.1f}"
        return str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(fmt(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def write_reports(results: dict, out_dir: Path) -> list[Path]:
    """``summary.json`` and ``summary.md``; returns the paths written. Plots are separate (`plot_sweeps`), so
    that a figure that fails can never take the numbers with it."""
    json_path, md_path = out_dir / "summary.json", out_dir / "summary.md"
    _write_atomically(json_path, json.dumps(results, indent=1))  # a kill mid-write leaves the last one whole
    rows = policy_rows(results)
    c = results["condition"]
    columns = TABLE_COLUMNS + [k for k in ARM_COLUMNS if any(k in r for r in rows)]
    md = [
        f"# Closed-loop evaluation ({c['env']})\n",
        ", ".join(f"{k}={v}" for k, v in c.items() if k != "env") + "\n",
        markdown_table(rows, columns),
        "",
    ]
    reasons = {r["policy"]: r["failure_reasons"] for r in rows if r.get("failure_reasons")}
    if reasons:
        md.append("Failed episodes by reason: " + json.dumps(reasons))
    for key, table in results.get("sweeps", {}).items():
        md.append(f"\n## Success against {key}\n")
        flat = [{"policy": name, **row} for name, rows_ in table.items() for row in rows_]
        md.append(markdown_table(flat, ["policy", key, *SWEEP_COLUMNS]))
    _write_atomically(md_path, "\n".join(md) + "\n")
    return [json_path, md_path]


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def plot_sweeps(results: dict, out_dir: Path) -> list[Path]:
    """``sweep_<key>.png`` (and .pdf) per sweep: success with its interval against the swept value."""
    paths = []
    for key, table in results.get("sweeps", {}).items():
        path = out_dir / f"sweep_{key}.png"
        plot_sweep(key, table, path)
        paths += [path, path.with_suffix(".pdf")]
    return paths


def plot_sweep(key: str, table: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name, rows in table.items():
        xs = [r[key] for r in rows]
        ys = [r["success_rate"] for r in rows]
        err = [
            [r["success_rate"] - r["success_ci_low"] for r in rows],
            [r["success_ci_high"] - r["success_rate"] for r in rows],
        ]
        ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, label=name)
    ax.set_xlabel(key)
    ax.set_ylabel("closed-loop success rate")
    ax.set_ylim(min(0.5, ax.get_ylim()[0]), 1.01)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    fig.savefig(path.with_suffix(".pdf"))
    plt.close(fig)
