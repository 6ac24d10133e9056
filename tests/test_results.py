"""docs/results.md as figures.py --all writes it, from a small store the test builds of runs with the reference
names (no training: the runs' metrics are logged directly)."""

from __future__ import annotations

import json

import pytest
from mlflow.entities import Metric
from mlflow.tracking import MlflowClient

import figures  # the repo-root script

EPOCHS = 130


def _training_run(client, exp: str, name: str, overrides: str, leaves: int = 15, spike: float = 1.0) -> str:
    """A finished training run: per-epoch curves whose validation action loss follows the training loss until epoch
    ``leaves`` and stays above twice it from there, the validation loss ``spike`` times its level at epoch 125; test
    and long metrics."""
    run = client.create_run(exp, run_name=name, tags={"overrides": overrides})
    rid = run.info.run_id
    metrics = []
    for e in range(EPOCHS):
        train_loss = 1.0 / (1 + min(e, 100))  # flat from epoch 100: no spike but what the run is given
        val_loss = (train_loss if e < leaves else 2 * train_loss + 0.1) * (spike if e == 125 else 1.0)
        for key, value in (
            ("train/action_loss", train_loss),
            ("val/action_loss", val_loss),
            ("train/action_acc", 0.9 + e / 2000),
            ("val/action_acc", 0.95 + min(e, 100) / 4000),
            ("train/arg_acc", 0.9),
            ("val/arg_acc", 0.97),
            ("train/arg_loss", 0.2),
            ("val/arg_loss", 0.3),
        ):
            metrics.append(Metric(key, value, 0, e))  # fmt: skip
    for i in range(0, len(metrics), 900):
        client.log_batch(rid, metrics=metrics[i : i + 900])
    finals = (("test/action_acc", 0.98), ("test/arg_acc", 0.96), ("long/action_acc", 0.82), ("long/arg_acc", 0.75),
              ("time/fit_seconds", 480.0))  # fmt: skip
    for key, value in finals:
        client.log_metric(rid, key, value)
    client.set_terminated(rid, "FINISHED")
    return rid


def _eval_run(client, exp: str, name: str, overrides: str, rates: dict[str, float], summary: dict | None = None):
    run = client.create_run(exp, run_name=name, tags={"run_type": "eval", "overrides": overrides})
    rid = run.info.run_id
    for policy, rate in rates.items():
        for key, value in (
            ("success_rate", rate),
            ("success_ci_low", rate - 0.001),
            ("success_ci_high", rate),
            ("episodes", 10000),
        ):
            client.log_metric(rid, f"{policy}/{key}", value)  # fmt: skip
    if summary is not None:
        client.log_text(rid, json.dumps(summary), "summary.json")
    client.set_terminated(rid, "FINISHED")
    return rid


@pytest.fixture
def store(tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    client = MlflowClient(uri)
    exp = client.create_experiment("swap-cubes", artifact_location=str(tmp_path / "artifacts"))
    return uri, client, exp


def test_results_after_a_plain_make_train_cover_that_run(store, tmp_path):
    """One run named paper-seed0 (what `make train` makes): its row, its figures, and for every other section the
    command that makes its runs."""
    uri, client, exp = store
    _training_run(client, exp, "paper-seed0", "experiment=paper")
    md, out = tmp_path / "results.md", tmp_path / "figs"
    assert figures.main(["--tracking-uri", uri, "--all", "--out", str(out), "--results-md", str(md)]) == 0
    text = md.read_text()
    assert (
        "| `paper-seed0` | 0.9750 | 0.9700 | 0.9800 | 0.9600 | 0.8200 | 0.7500 | — | 8.0 min | `python train.py experiment=paper` |"
        in text
    )
    assert "| `paper-seed0` | 15 | 1.00x | 1.00x |" in text, "Fig. 7a's shape: validation leaves at 15, no spike"
    assert text.count("Not in this store: `make reference-runs` makes it.") == 4  # fast, robust, permute, the arm
    for name in figures.PAPER_FIGURES:
        assert (out / f"{name}.png").exists()
    assert not (out / "paper_seeds_fig6a_action_accuracy.png").exists(), "one seed: no band"


def test_results_from_the_reference_runs_fill_every_table(store, tmp_path):
    uri, client, exp = store
    for s, (low, spike) in enumerate(((14, 1.0), (17, 2.5), (12, 1.0))):
        _training_run(client, exp, f"paper-seed{s}", f"experiment=paper seed={s}", low, spike)
        _eval_run(client, exp, f"paper-seed{s}@grid-0.2", "eval.batched=true", {"lstm": 0.85 + s / 100, "expert": 1.0})
    _training_run(client, exp, "robust-seed0", "experiment=robust")
    for cond, rate in (("wide-0.5", 0.9996), ("adversarial-0.2", 0.9978)):
        _eval_run(
            client, exp, f"robust-seed0@{cond}", f"checkpoint=runs:/robust-seed0 {cond}", {"lstm": rate, "expert": 1.0}
        )
    _training_run(client, exp, "permute-seed0", "experiment=permute")
    for n, rate in ((2, 1.0), (4, 0.9993), (6, 0.98)):
        _eval_run(client, exp, f"permute-seed0@n{n}", f"task=permute task.n_cubes={n}", {"lstm": rate, "expert": 1.0})
    _eval_run(
        client, exp, "permute-seed0@n4-planners", "task.n_cubes=4", {"lstm": 0.99, "pddl": 1.0, "open_loop": 0.31}
    )
    _eval_run(client, exp, "permute-cycles23-seed0@2+2", "task.goals=[[2,2]]", {"lstm": 0.97, "expert": 1.0})
    _eval_run(client, exp, "robust-seed0@arm-Panda", "env=robosuite", {"lstm": 1.0, "expert": 1.0})
    md, out = tmp_path / "results.md", tmp_path / "figs"
    assert figures.main(["--tracking-uri", uri, "--all", "--out", str(out), "--results-md", str(md)]) == 0
    text = md.read_text()
    assert "| mean [min, max] | 0.9750 [0.9750, 0.9750]" in text
    assert "| `paper-seed1` | 17 | 1.00x | 2.50x |" in text, "the seed whose validation loss spiked at epoch 125"
    assert "0.8600 [0.8500, 0.8700]" in text, "closed loop over the three seeds"
    assert "| `robust-seed0` | — | — | — | 0.9996 [0.9986, 0.9996] | — | 0.9978 [0.9968, 0.9978] |" in text
    assert "| set network (`experiment=permute`), seeds 0 | 1.0000 | — | 0.9993 | — | 0.9800 |" in text
    assert "| FF-Replan (Fast Downward) | — | — | 1.0000 [0.9990, 1.0000] | — | — |" in text
    assert "| `permute-cycles23-seed0` | — | — | 0.9700 [0.9690, 0.9700] | — |" in text
    assert "`robust-seed0@arm-Panda` | 10000/10000" in text
    assert "Not in this store" not in text.split("## `fast`")[0], "the paper's section is complete"
    assert (out / "paper_seeds_fig7a_action_loss.png").exists(), "three seeds: the band"


def test_readme_tables_from_the_store_between_their_markers(store, tmp_path):
    uri, client, exp = store
    for s in SEEDS_OF_TEST:
        _training_run(client, exp, f"permute-seed{s}", "experiment=permute")
        _eval_run(client, exp, f"permute-seed{s}@n4", "task.n_cubes=4", {"lstm": 0.998 + s / 1000, "expert": 1.0})
    _eval_run(client, exp, "robust-seed0@arm-Panda", "env=robosuite", {"lstm": 1.0, "expert": 1.0})
    readme = tmp_path / "README.md"
    readme.write_text(
        "# x\n<!-- results:start -->\nold\n<!-- results:end -->\nmiddle\n<!-- robots:start -->\n<!-- robots:end -->\n"
    )
    args = ["--tracking-uri", uri, "--all", "--out", str(tmp_path / "f"), "--results-md", str(tmp_path / "r.md")]
    assert figures.main([*args, "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert "old" not in text and "middle" in text
    assert (
        "| `permute`, N cubes: closed loop at 4 cubes (trained on 2 to 4) / 6 cubes (held out) | 0.9990 [0.9980, 1.0000] / — |"
        in text
    )
    assert "| Panda | 10000/10000 (10000/10000) | — | — | — |" in text
    assert (
        len(
            [
                line
                for line in text.split("<!-- results:start -->")[1].split("<!-- results:end -->")[0].splitlines()
                if line.startswith("| ")
            ]
        )
        <= 12
    )
    readme.write_text("# no markers\n")
    assert figures.cli([*args, "--readme", str(readme)]) == 2
    assert readme.read_text() == "# no markers\n"


SEEDS_OF_TEST = (0, 1, 2)
