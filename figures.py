"""The paper's figures and the results table, regenerated from tracked MLflow runs.

    python figures.py --run <run_id>            # Fig. 6a/6b/7a/7b of one training run
    python figures.py --runs <id>,<id>,<id>     # the same over a group (seeds): mean and min-max band
    python figures.py --tag sweep_id=<id>       # the group: finished training runs with that tag
    python figures.py --results                 # docs/results.md from the named recipe runs
    python figures.py --sweep <sweep_id>        # size sweep: accuracy and training time vs size
    python figures.py --all                     # everything above that the store has (the paper-seed* group too)

Figures are PNG + PDF under --out (default docs/figures) and are logged as artifacts to the run
or runs they came from.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from mlflow.tracking import MlflowClient  # noqa: E402

from src import REPO_ROOT  # noqa: E402

# PAPER_FIGURES: the names it draws, re-exported for the tests.
from src.tracking.figures import PAPER_FIGURES, history, save_figure, seed_group_figures  # noqa: E402, F401
from src.tracking.figures import paper_figures as tracked_paper_figures  # noqa: E402
from src.tracking.store import DEFAULT_TRACKING_URI  # noqa: E402

PAPER = {"val_action_acc": 0.973, "val_arg_acc": 0.995, "long_action_acc": 0.91}
# Training recipes the results table reports, by MLflow run name, with the command behind each.
RECIPES = {
    "paper-seed0": "python train.py experiment=paper seed=0",
    "paper-seed1": "python train.py experiment=paper seed=1",
    "paper-seed2": "python train.py experiment=paper seed=2",
    "paper-continuous": "python train.py experiment=paper encoding=continuous",
    "paper-more-data": "python train.py experiment=paper_more_data",
    "fast": "python train.py experiment=fast",
    "fast-continuous": "python train.py experiment=fast encoding=continuous",
    "robust": "python train.py experiment=robust",
    # Folded into robust by issue 25; its config is in git history (commit a6a16ec and before).
    "disturbances": "python train.py experiment=disturbances (before issue 25)",
}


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


def find_runs(client, experiment: str) -> dict[str, object]:
    """The newest FINISHED training run for each recipe name."""
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        raise FiguresError(f"no MLflow experiment {experiment!r} in this store")
    found = {}
    runs = client.search_runs(
        [exp.experiment_id], "attributes.status = 'FINISHED'", order_by=["attributes.start_time DESC"]
    )
    for r in runs:
        name = r.data.tags.get("mlflow.runName")
        if name in RECIPES and name not in found and r.data.tags.get("run_type") != "eval":
            found[name] = r
    return found


def eval_runs_for(client, experiment: str) -> dict[str, object]:
    """Per training run id, its grid evaluation at failure_p 0.2 without disturbances (most episodes)."""
    exp = client.get_experiment_by_name(experiment)
    out = {}
    query = (
        "tags.run_type = 'eval' and tags.env = 'grid' and params.`eval.failure_p` = '0.2' "
        "and params.`eval.disturb_p` = '0.0'"
    )
    for r in client.search_runs([exp.experiment_id], query, order_by=["attributes.start_time DESC"]):
        tid = r.data.tags.get("training_run_id")
        episodes = r.data.metrics.get("lstm/episodes", 0)
        if tid and (tid not in out or episodes > out[tid].data.metrics.get("lstm/episodes", 0)):
            out[tid] = r
    return out


def fmt(v, digits=4):
    return "—" if v is None else f"{v:.{digits}f}"


def results_table(client, experiment: str, out_md: Path, fig_dir: Path) -> Path:
    runs = find_runs(client, experiment)
    evals = eval_runs_for(client, experiment)
    lines = [
        "# Results: the paper against this project",
        "",
        "Generated by `python figures.py --results` from the MLflow store; every row names the command that",
        "trained it and its MLflow run id. Accuracies are teacher-forced per-step accuracies on held-out",
        "expert sequences (val: <= 30 steps; long: 31-100 steps, never seen in training). Closed-loop success",
        "is `evaluate.py env=grid` at eval.failure_p=0.2 (the eval run's episode count is given).",
        "",
        "| recipe | val action acc | val arg acc | long action acc | long arg acc | closed-loop success "
        "| train wall time | hardware | command | run |",
        "|---|---|---|---|---|---|---|---|---|---|",
        f"| paper (Keras, Table I) | {PAPER['val_action_acc']} | {PAPER['val_arg_acc']} "
        f"| {PAPER['long_action_acc']} | — | not reported | "
        "'few minutes to 2-3 hours' | i5-2500K 4.2 GHz | — | — |",
    ]
    for name, cmd in RECIPES.items():
        r = runs.get(name)
        if r is None:
            continue
        m = r.data.metrics
        ev = evals.get(r.info.run_id)
        success = "—"
        if ev is not None:
            em = ev.data.metrics
            success = (
                f"{em['lstm/success_rate']:.4f} [{em['lstm/success_ci_low']:.4f}, {em['lstm/success_ci_high']:.4f}] "
                f"({int(em['lstm/episodes'])} ep.)"
            )
        hw = f"{r.data.params.get('runtime/threads', '?')} CPU thread(s)"
        wall = m.get("time/fit_seconds")
        lines.append(
            f"| {name} | {fmt(best_of(client, r, 'val/action_acc'))} | {fmt(best_of(client, r, 'val/arg_acc'))} | "
            f"{fmt(m.get('long/action_acc'))} | {fmt(m.get('long/arg_acc'))} | {success} | "
            f"{wall / 60:.1f} min | {hw} | `{cmd}` | `{r.info.run_id[:8]}` |"
        )
    seeds = [runs[f"paper-seed{s}"] for s in range(3) if f"paper-seed{s}" in runs]
    if len(seeds) >= 2:
        lines += [
            "",
            f"Paper recipe over seeds {', '.join(r.data.tags['mlflow.runName'][-1] for r in seeds)} (mean ± sd):",
            "",
        ]
        for key in ("val/action_acc", "val/arg_acc", "long/action_acc", "long/arg_acc", "test/action_acc"):
            vals = [r.data.metrics[key] for r in seeds if key in r.data.metrics]
            if len(vals) >= 2:
                lines.append(
                    f"- `{key}` (last epoch; test/long: best checkpoint): "
                    f"{statistics.mean(vals):.4f} ± {statistics.stdev(vals):.4f}"
                )
    lines += [
        "",
        "`val` columns: the best epoch's value; `long` and closed-loop columns: the selected checkpoint (best",
        "val/action_acc, or best rollout/success_rate for robust and disturbances). Wall times were measured "
        "with up to",
        "five jobs sharing the 2 cores, so they overstate single-job times (see docs/benchmarks.md).",
    ]
    out_md.parent.mkdir(parents=True, exist_ok=True)
    out_md.write_text("\n".join(lines) + "\n")
    compare_encodings(client, runs, fig_dir)
    return out_md


def best_of(client, run, key: str):
    _, ys = history(client, run.info.run_id, key)
    return max(ys) if ys else None


def compare_encodings(client, runs: dict, out: Path) -> None:
    pairs = [("paper-seed0", "paper-continuous"), ("fast", "fast-continuous")]
    present = [(a, b) for a, b in pairs if a in runs and b in runs]
    if not present:
        return
    fig, axes = plt.subplots(1, len(present), figsize=(5 * len(present), 3.6), squeeze=False)
    for ax, (a, b) in zip(axes[0], present, strict=True):
        for name, style in ((a, "-"), (b, "--")):
            x, y = history(client, runs[name].info.run_id, "val/action_acc")
            ax.plot(x, y, style, label=f"{name} ({runs[name].data.params.get('encoding/name')})")
        ax.set_xlabel("epoch")
        ax.set_ylabel("val action accuracy")
        ax.set_ylim(0.8, 1.001)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("discrete (one-hot) vs continuous inputs")
    save(fig, out, "encoding_compare", client, [runs[n].info.run_id for pair in present for n in pair])


def length_figure(client, runs: dict, out: Path) -> None:
    """Accuracy on <= 30-step sequences (test) against the long split (31-100 steps)."""
    names = [n for n in RECIPES if n in runs and "long/action_acc" in runs[n].data.metrics]
    if not names:
        return
    fig, ax = plt.subplots(figsize=(max(5, 1.1 * len(names)), 3.6))
    xs = range(len(names))
    ax.bar(
        [x - 0.2 for x in xs], [runs[n].data.metrics["test/action_acc"] for n in names], 0.4, label="<= 30 steps (test)"
    )
    ax.bar(
        [x + 0.2 for x in xs],
        [runs[n].data.metrics["long/action_acc"] for n in names],
        0.4,
        label="31-100 steps (long)",
    )
    ax.axhline(PAPER["long_action_acc"], color="grey", ls=":", label="paper, long (0.91)")
    ax.set_xticks(list(xs), names, rotation=30, ha="right")
    ax.set_ylabel("action accuracy")
    ax.set_ylim(0.7, 1.0)
    ax.legend(fontsize=8)
    save(fig, out, "accuracy_vs_length", client, [runs[n].info.run_id for n in names])


def success_vs_failure(client, experiment: str, out: Path) -> None:
    """Closed-loop success against failure_p, from the newest evaluation run with that sweep."""
    exp = client.get_experiment_by_name(experiment)
    for r in client.search_runs([exp.experiment_id], "tags.run_type = 'eval'", order_by=["attributes.start_time DESC"]):
        local = client.download_artifacts(r.info.run_id, "summary.json")
        summary = json.loads(Path(local).read_text())
        table = summary.get("sweeps", {}).get("failure_p")
        if not table:
            continue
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
        save(fig, out, "success_vs_failure_p", client, [r.info.run_id])
        return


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
    p.add_argument("--results", action="store_true", help="write docs/results.md and the comparison figures")
    p.add_argument(
        "--all",
        action="store_true",
        help="--results, plus the paper figures of paper-seed0 and of the paper-seed0-2 group",
    )
    p.add_argument("--out", default=str(REPO_ROOT / "docs" / "figures"))
    p.add_argument("--results-md", default=str(REPO_ROOT / "docs" / "results.md"))
    args = p.parse_args(argv)
    client = MlflowClient(args.tracking_uri)
    out = Path(args.out)
    if not (args.run or args.runs or args.tag or args.sweep or args.results or args.all):
        p.error("pass --run, --runs, --tag, --sweep, --results or --all")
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
    if args.results or args.all:
        runs = find_runs(client, args.experiment)
        if args.all and "paper-seed0" in runs:
            paper_figures(client, runs["paper-seed0"].info.run_id, out)
        seeds = [runs[f"paper-seed{s}"].info.run_id for s in range(3) if f"paper-seed{s}" in runs]
        if args.all and len(seeds) >= 2:
            seed_group_figures(client, seeds, out, "paper_3seeds")
        print(results_table(client, args.experiment, Path(args.results_md), out))
        length_figure(client, runs, out)
        success_vs_failure(client, args.experiment, out)
    return 0


def cli(argv=None) -> int:
    try:
        return main(argv)
    except FiguresError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(cli())
