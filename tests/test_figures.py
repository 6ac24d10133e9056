"""figures.py draws the paper's figures from tracked runs and logs them to those runs."""

from __future__ import annotations

import pytest
from mlflow.tracking import MlflowClient

import figures  # the repo-root script
from src.training.run import run_training
from tests.helpers import compose_train

# Each test trains real runs to draw from.
pytestmark = pytest.mark.slow


@pytest.mark.usefixtures("seeded_store")
def test_paper_figures_and_results_table_from_a_real_run(tmp_path, tiny_overrides):
    cfg = compose_train([*tiny_overrides, "logger.run_name=paper-seed0"], tmp_path)
    metrics = run_training(cfg)
    uri = cfg.logger.tracking_uri
    out, md = tmp_path / "figs", tmp_path / "results.md"
    assert figures.main(["--tracking-uri", uri, "--all", "--out", str(out), "--results-md", str(md)]) == 0
    for name in figures.PAPER_FIGURES:
        assert (out / f"{name}.png").stat().st_size > 10_000 and (out / f"{name}.pdf").exists()
    table = md.read_text()
    assert "| `paper-seed0` |" in table and "Not in this store: `make reference-runs` makes it." in table
    logged = {a.path for a in MlflowClient(uri).list_artifacts(metrics["run_id"], "figures")}
    assert "figures/fig6a_action_accuracy.png" in logged
    assert figures.main(["--tracking-uri", uri, "--run", "nope"]) == 2


@pytest.mark.usefixtures("seeded_store")
def test_seed_group_figures_from_tagged_runs(tmp_path, tiny_overrides):
    ids = []
    for seed in (0, 1):
        cfg = compose_train([*tiny_overrides, f"seed={seed}", "+logger.tags.group=g", "test=false"], tmp_path)
        ids.append(run_training(cfg)["run_id"])
    uri, out = cfg.logger.tracking_uri, tmp_path / "figs"
    client = MlflowClient(uri)
    assert all(client.get_run(i).data.tags["group"] == "g" for i in ids)
    assert figures.main(["--tracking-uri", uri, "--tag", "group=g", "--out", str(out), "--prefix", "g"]) == 0
    for name in figures.PAPER_FIGURES:
        assert (out / f"g_{name}.png").stat().st_size > 10_000
    assert "figures/g_fig6a_action_accuracy.png" in {a.path for a in client.list_artifacts(ids[1], "figures")}
    assert figures.main(["--tracking-uri", uri, "--runs", ",".join(ids), "--out", str(out)]) == 0
    assert (out / "seeds_fig7b_argument_loss.pdf").exists()
    # A group of one, an unknown run, a malformed tag: one line and status 2.
    assert figures.cli(["--tracking-uri", uri, "--runs", ids[0], "--out", str(out)]) == 2
    assert figures.cli(["--tracking-uri", uri, "--runs", f"{ids[0]},nope", "--out", str(out)]) == 2
    assert figures.cli(["--tracking-uri", uri, "--tag", "group", "--out", str(out)]) == 2
