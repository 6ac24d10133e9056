"""The paper's Fig. 6a/6b/7a/7b drawn from a training run's metric histories (train.py logs them to every run;
``figures.py --run`` draws them again for any run)."""

from __future__ import annotations

from pathlib import Path

PAPER_FIGURES = {  # name: (title, metric, y label)
    "fig6a_action_accuracy": ("Fig. 6a: action accuracy", "action_acc", "accuracy"),
    "fig6b_argument_accuracy": ("Fig. 6b: single argument accuracy", "arg_acc", "accuracy"),
    "fig7a_action_loss": ("Fig. 7a: action loss", "action_loss", "cross-entropy"),
    "fig7b_argument_loss": ("Fig. 7b: argument loss", "arg_loss", "cross-entropy"),
}


def history(client, run_id: str, key: str) -> tuple[list[int], list[float]]:
    h = sorted(client.get_metric_history(run_id, key), key=lambda m: m.step)
    return [m.step for m in h], [m.value for m in h]


def save_figure(fig, out: Path, name: str, client=None, run_ids=(), formats=("png", "pdf")) -> list[Path]:
    """``<out>/<name>.<format>`` for each format, logged under ``figures/`` to each of ``run_ids``."""
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{name}.{fmt}" for fmt in formats]
    fig.tight_layout()
    for p in paths:
        fig.savefig(p, dpi=130)
    plt.close(fig)
    for rid in run_ids:
        for p in paths:
            client.log_artifact(rid, str(p), "figures")
    return paths


def _check_training_run(client, run_id: str) -> None:
    if not client.get_metric_history(run_id, "val/action_acc"):
        raise ValueError(f"run {run_id} has no val/action_acc history; is it a training run?")


def _draw(client, run_ids: list[str], out: Path, prefix: str, formats) -> list[Path]:
    """Fig. 6a/6b/7a/7b, train (blue) and validation (red) against epoch, logged to every run: one run's
    curves, or for several the per-epoch mean with a min-max band (over the epochs every run has)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    for rid in run_ids:
        _check_training_run(client, rid)
    group = len(run_ids) > 1
    made = []
    for name, (title, metric, ylabel) in PAPER_FIGURES.items():
        fig, ax = plt.subplots(figsize=(5, 3.6))
        for split, colour in (("train", "tab:blue"), ("val", "tab:red")):
            series = [dict(zip(*history(client, rid, f"{split}/{metric}"), strict=True)) for rid in run_ids]
            epochs = sorted(set.intersection(*(set(s) for s in series)))
            values = np.array([[s[e] for e in epochs] for s in series])
            label = "training" if split == "train" else "validation"
            if group:
                label += f" (mean of {len(run_ids)})"
                ax.fill_between(epochs, values.min(0), values.max(0), color=colour, alpha=0.25, linewidth=0)
            ax.plot(epochs, values.mean(0), color=colour, label=label)
        ax.set_xlabel("epoch")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title} (min-max band)" if group else title)
        ax.grid(alpha=0.3)
        ax.legend()
        made += save_figure(fig, out, f"{prefix}_{name}" if prefix else name, client, run_ids, formats)
    return made


def paper_figures(client, run_id: str, out: Path, formats=("png", "pdf")) -> list[Path]:
    """Fig. 6a/6b/7a/7b of one training run, as in the paper; logged to the run."""
    return _draw(client, [run_id], out, "", formats)


def seed_group_figures(
    client, run_ids: list[str], out: Path, prefix: str = "seeds", formats=("png", "pdf")
) -> list[Path]:
    """Fig. 6a/6b/7a/7b over a group of runs (e.g. seeds): the mean and a min-max band; logged to every run."""
    if len(run_ids) < 2:
        raise ValueError(f"a group needs at least two runs, got {len(run_ids)}")
    return _draw(client, run_ids, out, prefix, formats)
