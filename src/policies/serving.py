"""The planner as an MLflow pyfunc model: served by ``mlflow models serve``, loaded by ``mlflow.pyfunc.load_model``.

Input: one episode's observations, one row per step, columns `world.OBS_FIELDS` (integers) and, optionally,
``last_report`` (the executor's report, one of `REPORT_LABELS`; required by a model trained with
``encoding.failure_signal=true``, ignored by the others). Output: the
decision at each step, columns ``action`` (one of `world.ACTIONS`), ``x`` and ``y`` (-1 off Place). The model
resets the planner and steps it through the rows in order: the decisions `Planner.act` makes when it sees
those observations one by one.
"""

from __future__ import annotations

import threading
from pathlib import Path

import mlflow.pyfunc
import pandas as pd
from mlflow.models.signature import ModelSignature
from mlflow.types.schema import ColSpec, Schema

from src.policies.lstm import Planner
from src.task.observation import REPORT_KEY, REPORT_LABELS
from src.task.world import OBS_FIELDS

OUTPUT_COLUMNS = ("action", "x", "y")
CHECKPOINT_ARTIFACT = "checkpoint"


def signature() -> ModelSignature:
    return ModelSignature(
        inputs=Schema([*(ColSpec("long", c) for c in OBS_FIELDS), ColSpec("string", REPORT_KEY, required=False)]),
        outputs=Schema([ColSpec("string", "action"), ColSpec("long", "x"), ColSpec("long", "y")]),
    )


def decide_episode(planner: Planner, observations: pd.DataFrame) -> pd.DataFrame:
    """`Planner.act` on each row of one episode, from a fresh state."""
    planner.reset()
    rows = []
    reports = observations[REPORT_KEY] if REPORT_KEY in observations else [None] * len(observations)
    rows_in = observations[list(OBS_FIELDS)].itertuples(index=False)
    for (ax, ay, bx, by, grip, tx, ty), report in zip(rows_in, reports, strict=True):
        obs = {
            "cube_a": (int(ax), int(ay)),
            "cube_b": (int(bx), int(by)),
            "gripper_full": bool(grip),
            "temp": (int(tx), int(ty)),
        }
        if isinstance(report, str):
            obs[REPORT_KEY] = report
        d = planner.act(obs)
        rows.append((d.action, -1 if d.x is None else d.x, -1 if d.y is None else d.y))
    return pd.DataFrame(rows, columns=list(OUTPUT_COLUMNS))


class PlannerModel(mlflow.pyfunc.PythonModel):
    """The pyfunc flavour around a train.py checkpoint (logged as the ``checkpoint`` artifact)."""

    def load_context(self, context):
        self.planner = Planner.from_checkpoint(context.artifacts[CHECKPOINT_ARTIFACT])
        # The scoring server runs requests in threads; the planner's recurrent state is one per episode.
        self._lock = threading.Lock()

    # The type hint tells MLflow the input is a DataFrame, checked against the logged signature (a DataFrame hint
    # infers no schema of its own); without one MLflow warns on every load.
    def predict(self, context, model_input: pd.DataFrame, params: dict | None = None) -> pd.DataFrame:
        with self._lock:
            return decide_episode(self.planner, pd.DataFrame(model_input))


def log_planner_model(checkpoint: Path, code_root: Path, registered_model_name: str | None = None):
    """Log the checkpoint as the active run's ``planner`` model (and register it); returns MLflow's ModelInfo."""
    example = pd.DataFrame([[3, 4, 7, 1, 0, 0, 9, REPORT_LABELS[0]]], columns=[*OBS_FIELDS, REPORT_KEY])
    return mlflow.pyfunc.log_model(
        name="planner",
        python_model=PlannerModel(),
        artifacts={CHECKPOINT_ARTIFACT: str(checkpoint)},
        code_paths=[str(code_root)],  # the `src` package travels with the model, so any process can load it
        signature=signature(),
        input_example=example,
        registered_model_name=registered_model_name,
        pip_requirements=[],  # served with --env-manager local: the project's own environment
    )
