"""The planner as an MLflow pyfunc model: served by ``mlflow models serve``, loaded by ``mlflow.pyfunc.load_model``.

Input: one episode's observations, one row per step. The swap: columns `world.OBS_FIELDS` (whole numbers) and,
optionally, ``last_report`` (the executor's report, one of `REPORT_LABELS`; required by a model trained with
``encoding.failure_signal=true``, ignored by the others); output: the decision at each step, columns ``action`` (one
of `world.ACTIONS`), ``x`` and ``y`` (-1 off Place). A permute task: columns ``cubes``, ``goals``, ``temps`` (lists
of [x, y] cells), ``held`` (a cube's index, or null) and ``last_report``, the N-cube observation of
`src.task.observation`; output: ``action`` (Pick, Place or End), ``cube`` (-1 off Pick), ``x`` and ``y``. The model
resets the planner and steps it through the rows in order: the decisions `Planner.act` makes when it sees
those observations one by one.

A request the planner refuses (a value `Planner.act` refuses, a non-integer or a ``gripper_full`` other than 0/1, an
episode longer than the model's ``max_steps``) gets HTTP 400 whose message is one line naming the step and the
field, with no stack trace.
"""

from __future__ import annotations

import threading
from pathlib import Path

import mlflow.pyfunc
import numpy as np
import pandas as pd
from mlflow.exceptions import MlflowException
from mlflow.models.signature import ModelSignature
from mlflow.protos.databricks_pb2 import INVALID_PARAMETER_VALUE
from mlflow.types.schema import AnyType, ColSpec, Schema

from src.policies.lstm import Planner
from src.task.observation import CUBES_KEYS, REPORT_KEY, REPORT_LABELS
from src.task.spec import TaskSpec
from src.task.world import OBS_FIELDS

OUTPUT_COLUMNS = ("action", "x", "y")
CUBES_OUTPUT_COLUMNS = ("action", "cube", "x", "y")
CHECKPOINT_ARTIFACT = "checkpoint"
# The longest episode one request may hold, unless the model's config says otherwise: the longest episodes the
# planner is scored on (data.long_max_len). A request holds one episode and is answered in one thread, so a
# bound keeps one client from holding the model for seconds.
DEFAULT_MAX_STEPS = 100


class RefusedEpisode(MlflowException):
    """An episode the planner refuses: HTTP 400 whose message is the one-line reason.

    The scoring server rewrites the message of an MlflowException raised by ``predict`` to lead with a dump of
    the request (mlflow.pyfunc.scoring_server ``invocations``); this one keeps its reason as the message."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason, error_code=INVALID_PARAMETER_VALUE)

    @property
    def message(self) -> str:
        return self.reason

    @message.setter
    def message(self, value: str) -> None:
        pass  # the server's rewrite; `reason` stays the message


def _integer(value, field: str, step: int) -> int:
    """A cell coordinate or flag of one row as an int, or ValueError if it is not a whole number."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer | float | np.floating):
        raise ValueError(f"step {step}: {field}={value!r} must be an integer")
    if not float(value).is_integer():
        raise ValueError(f"step {step}: {field}={value!r} must be an integer")
    return int(value)


def signature(task: TaskSpec | None = None) -> ModelSignature:
    # The observation columns are typed Any, not long: the scoring server casts a request's values to the schema's
    # type before `predict` sees them, and a cast to long turns 3.5 into 3 (double refuses int64 columns);
    # `decide_episode` checks each value and refuses any that is not a whole number.
    report = ColSpec("string", REPORT_KEY, required=False)
    if task is not None and not task.is_swap:
        inputs = [
            *(ColSpec(AnyType(), c) for c in CUBES_KEYS if c != "held"),
            ColSpec(AnyType(), "held", required=False),
        ]
        outputs = [ColSpec("string", "action"), *(ColSpec("long", c) for c in CUBES_OUTPUT_COLUMNS[1:])]
        return ModelSignature(inputs=Schema([*inputs, report]), outputs=Schema(outputs))
    return ModelSignature(
        inputs=Schema([*(ColSpec(AnyType(), c) for c in OBS_FIELDS), report]),
        outputs=Schema([ColSpec("string", "action"), ColSpec("long", "x"), ColSpec("long", "y")]),
    )


def _cells(value, field: str, step: int) -> list:
    """A row's list of [x, y] cells (as JSON gives them: lists of numbers), each coordinate a whole number."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple):
        raise ValueError(f"step {step}: {field}={value!r} must be a list of [x, y] cells")
    cells = []
    for i, cell in enumerate(value):
        if isinstance(cell, np.ndarray):
            cell = cell.tolist()
        if not isinstance(cell, list | tuple) or len(cell) != 2:
            raise ValueError(f"step {step}: {field}[{i}]={cell!r} must be an [x, y] cell")
        cells.append(tuple(_integer(v, f"{field}[{i}]", step) for v in cell))
    return cells


def _cubes_observation(row: dict, step: int) -> dict:
    """One request row of a permute task's model as the planner's observation dict."""
    held = row.get("held")
    if held is None or (isinstance(held, float) and np.isnan(held)):
        held = None
    else:
        held = _integer(held, "held", step)
    obs = {k: _cells(row[k], k, step) for k in ("cubes", "goals", "temps")}
    obs["held"] = held
    if isinstance(row.get(REPORT_KEY), str):
        obs[REPORT_KEY] = row[REPORT_KEY]
    return obs


def decide_episode(planner: Planner, observations: pd.DataFrame, max_steps: int = DEFAULT_MAX_STEPS) -> pd.DataFrame:
    """`Planner.act` on each row of one episode, from a fresh state; a ValueError naming the step and the field
    for a row `Planner.act` refuses, a value that is not a whole number, or more than ``max_steps`` rows."""
    if len(observations) > max_steps:
        raise ValueError(
            f"the episode has {len(observations)} steps; at most {max_steps} are allowed per request "
            "(the model's max_steps)"
        )
    planner.reset()
    if not planner.task.is_swap:
        missing = [k for k in ("cubes", "goals", "temps") if k not in observations]
        if missing:
            raise ValueError(f"the request has no columns {missing}; a permute task's model takes {list(CUBES_KEYS)}")
        decided = []
        for step, row in enumerate(observations.to_dict("records")):
            try:
                d = planner.act(_cubes_observation(row, step))
            except ValueError as e:
                raise ValueError(e if str(e).startswith(f"step {step}:") else f"step {step}: {e}") from None
            decided.append((d.action, -1 if d.cube is None else d.cube, *((-1, -1) if d.x is None else (d.x, d.y))))
        return pd.DataFrame(decided, columns=list(CUBES_OUTPUT_COLUMNS))
    rows = []
    reports = observations[REPORT_KEY] if REPORT_KEY in observations else [None] * len(observations)
    rows_in = observations[list(OBS_FIELDS)].itertuples(index=False)
    for step, (values, report) in enumerate(zip(rows_in, reports, strict=True)):
        ax, ay, bx, by, grip, tx, ty = (_integer(v, f, step) for v, f in zip(values, OBS_FIELDS, strict=True))
        if grip not in (0, 1):
            raise ValueError(f"step {step}: gripper_full={grip} must be 0 or 1")
        obs = {"cube_a": (ax, ay), "cube_b": (bx, by), "gripper_full": bool(grip), "temp": (tx, ty)}
        if isinstance(report, str):
            obs[REPORT_KEY] = report
        try:
            d = planner.act(obs)
        except ValueError as e:
            raise ValueError(f"step {step}: {e}") from None
        rows.append((d.action, -1 if d.x is None else d.x, -1 if d.y is None else d.y))
    return pd.DataFrame(rows, columns=list(OUTPUT_COLUMNS))


class PlannerModel(mlflow.pyfunc.PythonModel):
    """The pyfunc flavour around a train.py checkpoint (logged as the ``checkpoint`` artifact)."""

    def load_context(self, context):
        self.planner = Planner.from_checkpoint(context.artifacts[CHECKPOINT_ARTIFACT])
        self.max_steps = int((context.model_config or {}).get("max_steps", DEFAULT_MAX_STEPS))
        # The scoring server runs requests in threads; the planner's recurrent state is one per episode.
        self._lock = threading.Lock()

    # The type hint tells MLflow the input is a DataFrame, checked against the logged signature (a DataFrame hint
    # infers no schema of its own); without one MLflow warns on every load.
    def predict(self, context, model_input: pd.DataFrame, params: dict | None = None) -> pd.DataFrame:
        with self._lock:
            try:
                return decide_episode(self.planner, pd.DataFrame(model_input), self.max_steps)
            except ValueError as e:
                raise RefusedEpisode(str(e)) from None


def input_example(task: TaskSpec | None = None) -> pd.DataFrame:
    """One observation row of the task's request (a permute task's: three cubes on a 10x10 board)."""
    if task is not None and not task.is_swap:
        row = {"cubes": [[3, 4], [7, 1], [5, 5]], "goals": [[7, 1], [5, 5], [3, 4]], "temps": [[0, 9]] * task.n_temps,
               "held": None, REPORT_KEY: REPORT_LABELS[0]}  # fmt: skip
        row["temps"] = [[0, 9 - j] for j in range(task.n_temps)]
        return pd.DataFrame([row])
    return pd.DataFrame([[3, 4, 7, 1, 0, 0, 9, REPORT_LABELS[0]]], columns=[*OBS_FIELDS, REPORT_KEY])


def log_planner_model(
    checkpoint: Path,
    code_root: Path,
    registered_model_name: str | None = None,
    max_steps: int = DEFAULT_MAX_STEPS,
    task: TaskSpec | None = None,
):
    """Log the checkpoint as the active run's ``planner`` model (and register it), serving episodes of at most
    ``max_steps`` rows (``model_config``); returns MLflow's ModelInfo."""
    example = input_example(task)
    return mlflow.pyfunc.log_model(
        name="planner",
        python_model=PlannerModel(),
        artifacts={CHECKPOINT_ARTIFACT: str(checkpoint)},
        code_paths=[str(code_root)],  # the `src` package travels with the model, so any process can load it
        signature=signature(task),
        input_example=example,
        registered_model_name=registered_model_name,
        model_config={"max_steps": int(max_steps)},
        pip_requirements=[],  # served with --env-manager local: the project's own environment
    )
