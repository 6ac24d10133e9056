"""evaluate.py on a permute task: the grid one at a time and batched, the baselines, the summary's task fields, the
settings a checkpoint cannot run, and the served model for N cubes."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from src.config.errors import ConfigError
from src.evaluation.run import run_evaluation
from tests.helpers import REPO, compose_eval, one_line_error

# Every test here trains the tiny permute checkpoint or runs evaluate.py.
pytestmark = pytest.mark.slow


def test_a_permute_evaluation_reports_the_task_and_its_moves(tiny_permute_checkpoint, tmp_path):
    """N = 3 one episode at a time: the expert and FF-Replan solve every episode, the open-loop plan fails after the
    first failure it meets, and the summary says which task, each cycle type's share and success, the fewest
    moves and the moves over them."""
    cfg = compose_eval(
        [f"checkpoint={tiny_permute_checkpoint}", "task=permute", "task.n_cubes=3", "eval.episodes=12",
         "eval.baselines=[expert,pddl,open_loop]", "eval.failure_p=0.3", "~logger"],
        tmp_path,
    )  # fmt: skip
    results = run_evaluation(cfg)
    condition = results["condition"]
    assert condition["task"] == {"name": "permute", "n_cubes": [3], "goals": "derangement", "n_temps": 1}
    assert condition["max_steps"] == 150, "the task's budget: 50 per cube"
    for name in ("expert", "pddl"):
        assert results[name]["success_rate"] == 1.0, name
    assert results["open_loop"]["success_rate"] < 1.0
    for name in ("lstm", "expert", "pddl", "open_loop"):
        r = results[name]
        assert r["n_cubes"] == {"3": 12} and set(r["cycle_types"]) == {"3"}, name
        assert r["min_moves_mean"] == 4.0, "a 3-cycle: one cube parked, two moved, the parked one home"
    assert results["expert"]["excess_moves_mean"] > 0, "failures cost moves"
    rows = [json.loads(x) for x in (tmp_path / "out" / "episodes.jsonl").read_text().splitlines()]
    assert {r["policy"] for r in rows} == {"lstm", "expert", "pddl", "open_loop"}
    assert all(r["n_cubes"] == 3 and r["cycle_type"] == [3] and r["min_moves"] == 4 for r in rows)


def test_a_set_network_runs_batched_on_more_cubes_than_it_saw(tiny_permute_checkpoint, tmp_path):
    """Trained on 2 and 3 cubes, the checkpoint runs batched grid episodes of 5 (the expert beside it succeeds in
    all), and of any cycle type the goal family draws."""
    cfg = compose_eval(
        [f"checkpoint={tiny_permute_checkpoint}", "task=permute", "task.n_cubes=5", "task.goals=any",
         "eval.batched=true", "eval.episodes=400", "eval.baselines=[expert]", "~logger"],
        tmp_path,
    )  # fmt: skip
    results = run_evaluation(cfg)
    assert results["lstm"]["episodes"] == 400 and results["lstm"]["n_cubes"] == {"5": 400}
    assert results["expert"]["success_rate"] == 1.0
    assert {"5", "3+2", "4", "2"} <= set(results["expert"]["cycle_types"])


@pytest.mark.parametrize(
    "overrides,named",
    [
        (["task.n_cubes=7"], "task.n_cubes=7 is not allowed; a task has 2 to 6 cubes"),
        (["task.n_temps=0"], "task.n_temps=0 is not allowed"),
        (["task.goals=nope"], "task.goals='nope' is not allowed"),
        (["task.n_cubes=4", "task.n_temps=2"], "task.n_temps=2 is not allowed for checkpoint="),
    ],
)
def test_a_task_the_checkpoint_cannot_run_is_one_line(overrides, named, tiny_permute_checkpoint, tmp_path):
    cfg = compose_eval([f"checkpoint={tiny_permute_checkpoint}", "task=permute", *overrides], tmp_path)
    with pytest.raises(ConfigError) as refused:
        run_evaluation(cfg)
    assert named in str(refused.value) and "\n" not in str(refused.value)
    assert not (tmp_path / "mlruns").exists()


def test_a_swap_checkpoint_at_four_cubes_is_refused_with_exit_2(tiny_checkpoint, tmp_path):
    args = [sys.executable, "evaluate.py", f"checkpoint={tiny_checkpoint}", "task=permute", "task.n_cubes=4",
            f"paths.mlruns_dir={tmp_path}/m", f"hydra.run.dir={tmp_path}/o"]  # fmt: skip
    line = one_line_error(subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=300))
    assert "was trained on task=swap; it cannot be evaluated on task=permute with 4 cubes" in line
    assert not (tmp_path / "m").exists()


def test_more_cubes_than_free_cells_is_refused_before_training(tmp_path):
    from src.training.run import run_training
    from tests.helpers import TINY_PERMUTE, compose_train

    cfg = compose_train([*TINY_PERMUTE, "data.grid_size=3", "task.n_cubes=6", "task.n_temps=3"], tmp_path)
    with pytest.raises(ConfigError, match="needs more cells than the 3x3 grid has free"):
        run_training(cfg)
    assert not (tmp_path / "cache").exists()


def test_a_non_boolean_end_gate_is_refused_before_training(tmp_path):
    from src.training.run import run_training
    from tests.helpers import TINY_PERMUTE, compose_train

    cfg = compose_train([*TINY_PERMUTE, "model.net.end_gate=1"], tmp_path)
    with pytest.raises(ConfigError, match=r"model.net.end_gate=1 is not allowed; choose one of \[False, True\]"):
        run_training(cfg)
    assert not (tmp_path / "cache").exists()


def _cubes_frame(seed: int) -> pd.DataFrame:
    """An expert episode of 4 cubes as the served model's request rows."""
    from src.data.generator import run_expert_episode
    from src.task.spec import ObsLayout, TaskSpec
    from src.task.world import FailureModel

    spec = TaskSpec("permute", (4,), "derangement", 1)
    ep = run_expert_episode(10, np.random.default_rng(seed), FailureModel(0.3, 0.3, 0.0), task=spec)
    layout, rows = ObsLayout(4, 1), []
    for row in ep.obs.tolist():
        rows.append({
            "cubes": [row[2 * j : 2 * j + 2] for j in range(4)],
            "goals": [row[layout.goal_column(j) : layout.goal_column(j) + 2] for j in range(4)],
            "temps": [row[layout.temp_column(0) : layout.temp_column(0) + 2]],
            "held": None if row[layout.held_column] < 0 else row[layout.held_column],
            "last_report": "ok",
        })  # fmt: skip
    return pd.DataFrame(rows)


def test_the_served_permute_model_decides_as_planner_act(tiny_permute_checkpoint, tmp_path):
    """The pyfunc model of a permute checkpoint, logged and loaded back, answers each row as `Planner.act` does
    when it sees the rows one by one; a request it refuses is one line naming the step."""
    import mlflow

    from src import REPO_ROOT
    from src.policies.lstm import Planner
    from src.policies.serving import RefusedEpisode, log_planner_model
    from src.task.spec import TaskSpec

    mlflow.set_tracking_uri(f"sqlite:///{tmp_path}/mlflow.db")
    with mlflow.start_run() as run:
        log_planner_model(tiny_permute_checkpoint, REPO_ROOT / "src", task=TaskSpec("permute", (2, 3), "derangement"))
    model = mlflow.pyfunc.load_model(f"runs:/{run.info.run_id}/planner")
    frame = _cubes_frame(seed=2)
    got = [tuple(r) for r in model.predict(frame).itertuples(index=False)]
    planner = Planner.from_checkpoint(tiny_permute_checkpoint)
    planner.reset()
    want = []
    for row in frame.to_dict("records"):
        obs = {**row, "cubes": [tuple(c) for c in row["cubes"]], "goals": [tuple(c) for c in row["goals"]],
               "temps": [tuple(c) for c in row["temps"]], "held": None if pd.isna(row["held"]) else int(row["held"])}  # fmt: skip
        d = planner.act(obs)
        want.append((d.action, -1 if d.cube is None else d.cube, *((-1, -1) if d.x is None else (d.x, d.y))))
    assert got == want and {a for a, *_ in got} <= {"Pick", "Place", "End"}
    bad = frame.copy()
    bad.at[1, "cubes"] = [[1, 1], [1, 1], [2, 2], [3, 3]]
    with pytest.raises(RefusedEpisode, match="^step 1: observation puts two cubes on one cell"):
        model.predict(bad)
