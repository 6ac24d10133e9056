"""The paper's figures and docs/results.md, regenerated from tracked MLflow runs.

    python figures.py --all                     # docs/results.md and the figures, from the runs named
                                                # paper-seed0..2, robust-seed0..2, ... (make reference-runs)
    python figures.py --all --readme README.md  # and the README's result and robot tables
    python figures.py --run <run_id>            # Fig. 6a/6b/7a/7b of one training run
    python figures.py --runs <id>,<id>,<id>     # the same over a group (seeds): mean and min-max band
    python figures.py --tag sweep_id=<id>       # the group: finished training runs with that tag
    python figures.py --sweep <sweep_id>        # size sweep: accuracy and training time vs size

Figures are PNG + PDF under --out (default docs/figures) and are logged as artifacts to the run
or runs they came from.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from mlflow.tracking import MlflowClient  # noqa: E402

from src import REPO_ROOT  # noqa: E402

# PAPER_FIGURES: the names it draws, re-exported for the tests.
from src.tracking.figures import PAPER_FIGURES, history, save_figure, seed_group_figures  # noqa: E402, F401
from src.tracking.figures import paper_figures as tracked_paper_figures  # noqa: E402
from src.tracking.results import write_readme_tables, write_results  # noqa: E402
from src.tracking.store import DEFAULT_TRACKING_URI  # noqa: E402


class FiguresError(Exception):
    """A user's mistake (unknown run, experiment or tag): one line on stderr, exit status 2."""


def save(fig, out: Path, name: str, client=None, run_ids=()) -> list[Path]:
    return save_figure(fig, out, name, client, run_ids)


def paper_figures(client, run_id: str, out: Path) -> list[Path]:
    try:
        return tracked_paper_figures(client, run_id, out)
    except ValueError as exc:
        raise FiguresError(f"{exc}") from exc


def group_run_ids(client, experiment: str, runs: str | None, tag: str | None) -> list[str]:
    """The run ids of ``--runs a,b,c`` (each must exist), or of the finished training runs with ``--tag k=v``."""
    if runs:
        ids = [r.strip() for r in runs.split(",") if r.strip()]
        for rid in ids:
            try:
                client.get_run(rid)
            except Exception as exc:  # MLflow raises several types for an unknown run
                raise FiguresError(f"--runs: no MLflow run {rid!r} in this store") from exc
        return ids
    key, sep, value = tag.partition("=")
    if not sep or not key:
        raise FiguresError(f"--tag {tag!r} is not allowed; pass --tag KEY=VALUE, e.g. --tag sweep_id=<id>")
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        raise FiguresError(f"no MLflow experiment {experiment!r} in this store")
    found = client.search_runs(
        [exp.experiment_id],
        f"tags.`{key}` = '{value}' and attributes.status = 'FINISHED'",
        order_by=["attributes.start_time ASC"],
    )
    return [r.info.run_id for r in found if r.data.tags.get("run_type") != "eval"]


def draw_named(client, out: Path) -> Callable[[dict], list[str]]:
    """What ``--all`` draws beside docs/results.md, from the named runs: Fig. 6/7 of ``paper-seed0`` (or the lowest
    seed the store has), the mean and min-max band over the paper seeds, and success against failure_p at 4
    cubes."""

    def draw(runs: dict) -> list[str]:
        seeds = [runs[f"paper-seed{s}"].info.run_id for s in range(3) if f"paper-seed{s}" in runs]
        if seeds:
            paper_figures(client, seeds[0], out)
        if len(seeds) >= 2:
            seed_group_figures(client, seeds, out, "paper_seeds")
        sweep = runs.get("permute-seed0@n4-sweep")
        if sweep is not None:
            success_vs_failure(client, sweep, out)
        return []

    return draw


def success_vs_failure(client, run, out: Path) -> None:
    """Closed-loop success against failure_p, from an evaluation run with that sweep (its summary.json)."""
    summary = json.loads(Path(client.download_artifacts(run.info.run_id, "summary.json")).read_text())
    table = summary.get("sweeps", {}).get("failure_p")
    if not table:
        return
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for name, rows in table.items():
        ax.errorbar(
            [x["failure_p"] for x in rows],
            [x["success_rate"] for x in rows],
            yerr=[
                [x["success_rate"] - x["success_ci_low"] for x in rows],
                [x["success_ci_high"] - x["success_rate"] for x in rows],
            ],
            marker="o",
            capsize=3,
            label=name,
        )
    ax.set_xlabel("failure_p (evaluation)")
    ax.set_ylabel("closed-loop success")
    ax.grid(alpha=0.3)
    ax.legend()
    save(fig, out, "success_vs_failure_p", client, [run.info.run_id])


def best_of(client, run, key: str):
    _, ys = history(client, run.info.run_id, key)
    return max(ys) if ys else None


def size_figure(client, experiment: str, sweep_id: str, out: Path) -> None:
    exp = client.get_experiment_by_name(experiment)
    runs = client.search_runs([exp.experiment_id], f"tags.sweep_id = '{sweep_id}' and attributes.status = 'FINISHED'")
    if not runs:
        raise FiguresError(f"no finished runs with sweep_id {sweep_id!r}")
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.6))
    colours = {"1": "tab:blue", "2": "tab:orange", "3": "tab:green"}
    for r in sorted(runs, key=lambda r: r.data.params["model/net/num_layers"]):
        layers, units = r.data.params["model/net/num_layers"], r.data.params["model/net/hidden_size"]
        acc, secs = best_of(client, r, "val/action_acc"), r.data.metrics.get("time/fit_seconds", 0) / 60
        colour = colours.get(layers, "tab:grey")
        a1.scatter(int(units), acc, color=colour, label=f"{layers} layer(s)")
        a2.scatter(secs, acc, color=colour)
        a2.annotate(f"{layers}x{units}", (secs, acc), fontsize=7)
    a1.set_xlabel("units per layer")
    a2.set_xlabel("training time (min)")
    for ax in (a1, a2):
        ax.set_ylabel("best val action accuracy")
        ax.grid(alpha=0.3)
    handles, labels = a1.get_legend_handles_labels()
    uniq = dict(zip(labels, handles, strict=False))
    a1.legend(uniq.values(), uniq.keys(), fontsize=8)
    save(fig, out, "size_vs_accuracy", client, [r.info.run_id for r in runs])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tracking-uri", default=DEFAULT_TRACKING_URI)
    p.add_argument("--experiment", default="swap-cubes")
    p.add_argument("--run", help="training run id for the paper's four figures")
    p.add_argument("--runs", help="comma-separated training run ids: Fig. 6a-7b as mean and min-max band")
    p.add_argument("--tag", help="KEY=VALUE: the group is the finished training runs with that tag")
    p.add_argument("--prefix", default="seeds", help="file name prefix of the group figures (default: seeds)")
    p.add_argument("--sweep", help="sweep id (tag) of a size sweep")
    p.add_argument(
        "--all", action="store_true", help="docs/results.md and the figures, from the runs make reference-runs names"
    )
    p.add_argument("--out", default=str(REPO_ROOT / "docs" / "figures"))
    p.add_argument("--results-md", default=str(REPO_ROOT / "docs" / "results.md"))
    p.add_argument("--readme", help="with --all: also rewrite this README's result and robot tables (README.md)")
    args = p.parse_args(argv)
    client = MlflowClient(args.tracking_uri)
    out = Path(args.out)
    if not (args.run or args.runs or args.tag or args.sweep or args.all):
        p.error("pass --run, --runs, --tag, --sweep or --all")
    if args.runs or args.tag:
        ids = group_run_ids(client, args.experiment, args.runs, args.tag)
        try:
            for path in seed_group_figures(client, ids, out, args.prefix):
                print(path)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    if args.run:
        try:
            client.get_run(args.run)
        except Exception:
            print(f"error: no MLflow run {args.run!r} in {args.tracking_uri}", file=sys.stderr)
            return 2
        for path in paper_figures(client, args.run, out):
            print(path)
    if args.sweep:
        size_figure(client, args.experiment, args.sweep, out)
    if args.all:
        print(write_results(client, args.experiment, Path(args.results_md), draw_named(client, out)))
        if args.readme:
            try:
                print(write_readme_tables(client, args.experiment, Path(args.readme)))
            except ValueError as exc:
                raise FiguresError(str(exc)) from exc
    return 0


def cli(argv=None) -> int:
    try:
        return main(argv)
    except FiguresError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(cli())
