"""Helpers the test modules share: composing configs in-process, the command lines of the entry points, waiting on
a process, fault injection, a real ``mlflow server`` on 127.0.0.1, and the PDDL replanner's closed loop.

Fault injection is switched on by environment variables so that the runs being compared keep one config (and so one
run key): `FAULT`, ``+callbacks.fault._target_=tests.fault_injection.FaultInjection``. The server's backend store is
PostgreSQL where SWAP_TEST_POSTGRES names one (as CI's `.ci/postgres.sh` does), sqlite otherwise, with proxied
artifacts.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import requests
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

from src.task import world
from src.task.decision import Decision
from src.task.events import Event

REPO = Path(__file__).resolve().parents[1]
CONF_DIR = REPO / "conf"

STALL_TEST = "SWAP_TEST_STALL_IN_TEST"  # a marker path: written when the test phase starts, then it sleeps
EPOCH_SLEEP = "SWAP_TEST_EPOCH_SLEEP"  # seconds to sleep at the end of every training epoch
FAULT = "+callbacks.fault._target_=tests.fault_injection.FaultInjection"  # the override that installs it


# ---- configs composed in-process ------------------------------------------------------------------------------


def search_only(cfg: DictConfig, overrides: list[str], tmp_path: Path) -> None:
    """``paths.resume_search_dirs`` is ``tmp_path`` unless an override sets it: resume and the orphan check look
    at the test's own runs, not at the clone's ``outputs/`` and ``multirun/``, where a user's own runs are."""
    if not any(o.lstrip("+").startswith("paths.resume_search_dirs=") for o in overrides):
        cfg.paths.resume_search_dirs = [str(tmp_path)]


def compose_train(overrides: list[str], tmp_path: Path, config_name: str = "train") -> DictConfig:
    """compose() the training config (``train_perception``: the board encoder's) as a job of that command line
    has it (`run_training` runs it), with its outputs in ``tmp_path/out`` and its cache and MLflow store under
    ``tmp_path`` unless an override names them."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose(config_name=config_name, overrides=overrides, return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    named = {o.split("=", 1)[0].lstrip("+") for o in overrides}
    with open_dict(cfg):
        cfg.paths.output_dir = str(tmp_path / "out")
        for key in ("cache_dir", "mlruns_dir"):
            if f"paths.{key}" not in named:
                cfg.paths[key] = str(tmp_path / key.removesuffix("_dir"))
        search_only(cfg, overrides, tmp_path)
        cfg.threads = 1
        del cfg["hydra"]  # a real job's config has no hydra node either
    return cfg


def compose_eval(overrides: list[str], tmp_path: Path) -> DictConfig:
    """compose() the evaluation config with outputs and MLflow store under ``tmp_path``."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose(config_name="eval", overrides=overrides)
    with open_dict(cfg):
        cfg.paths.output_dir = str(tmp_path / "out")
        cfg.paths.mlruns_dir = str(tmp_path / "mlruns")
        search_only(cfg, overrides, tmp_path)
    return cfg


def small_training_setup(tmp_path: Path, overrides: list[str]):
    """(cfg, module, set-up datamodule) of a small training config: 8 validation episodes, batch 16, lr 0.01,
    the weights drawn after seeding torch with 0."""
    import torch

    from src.training.builder import build

    cfg = compose_train(["data.n_val=8", "data.batch_size=16", "model.optimizer.lr=0.01", *overrides], tmp_path)
    torch.manual_seed(0)
    _, dm, module = build(cfg)
    dm.setup()
    return cfg, module, dm


# A permute task's tiny training run: the set network on 2 to 3 cubes, robust's widened failures.
TINY_PERMUTE = ["experiment=permute", "debug=tiny", "task.n_cubes=[2,3]", "data.n_train=64", "data.n_val=16",
                "data.n_test=16", "data.n_long=8", "data.batch_size=16", "model.net.d_model=16", "model.net.heads=2",
                "callbacks.grid_rollout.episodes=20", "callbacks.progress_bar=null", "threads=1"]  # fmt: skip


# ---- the entry points as commands -----------------------------------------------------------------------------

# The small training run of the process tests: its command line (`train_args`) and, without the interpreter and
# script, its overrides for `compose_train`.
TRAIN_EPOCHS = 5


def train_args(tmp: Path, run_dir: str, experiment: str, *extra: str) -> list[str]:
    """``python train.py`` on a small run in ``tmp/run_dir``, logging to experiment ``experiment`` of
    ``tmp/mlruns``, with its cache in ``tmp/cache`` and resume looking in ``tmp`` only."""
    return [
        sys.executable,
        "train.py",
        "data.n_train=240",
        "data.n_val=40",
        "data.n_test=20",
        "data.n_long=10",
        f"trainer.max_epochs={TRAIN_EPOCHS}",
        "threads=1",
        "callbacks.progress_bar=null",
        f"hydra.run.dir={tmp / run_dir}",
        f"paths.mlruns_dir={tmp / 'mlruns'}",
        f"paths.cache_dir={tmp / 'cache'}",
        f"paths.resume_search_dirs=[{tmp}]",
        f"logger.experiment_name={experiment}",
        *extra,
    ]


def train_in_process(tmp: Path, run_dir: str, experiment: str, *extra: str) -> dict:
    """The run of `train_args` (the same run key), run by `run_training` in this process."""
    from src.training.run import run_training

    overrides = train_args(tmp, run_dir, experiment, *extra)[2:]
    cfg = compose_train([o for o in overrides if not o.startswith("hydra.run.dir=")], tmp)
    with open_dict(cfg):
        cfg.paths.output_dir = str(tmp / run_dir)
    return run_training(cfg)


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    """The one line a refused command printed on stderr (exit status 2); fails otherwise."""
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), proc.stderr[-3000:]
    return lines[0]


def wait_until(done, proc, what: str, timeout: float = 300, detail=lambda: "") -> None:
    """Poll ``done()`` until it is true; fail if ``proc`` ends first or ``timeout`` seconds pass."""
    deadline = time.monotonic() + timeout
    while not done():
        assert proc.poll() is None, f"the process ended before {what}: {detail()}"
        assert time.monotonic() < deadline, f"no {what} within {timeout} s: {detail()}"
        time.sleep(0.05)


def wait_for_checkpoint(proc, ckpt: Path, min_epoch: int, timeout: float = 240) -> None:
    """Wait until ``ckpt`` holds epoch ``min_epoch`` or later; fail if ``proc`` ends first."""
    import torch

    def reached() -> bool:
        try:
            return ckpt.is_file() and torch.load(ckpt, map_location="cpu", weights_only=True)["epoch"] >= min_epoch
        except Exception:  # written as we read it
            return False

    wait_until(reached, proc, f"a checkpoint of epoch {min_epoch} at {ckpt}", timeout)


def mlflow_runs(tmp: Path, experiment: str) -> list:
    """The runs of ``experiment`` in ``tmp/mlruns/mlflow.db`` (none if it does not exist)."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{tmp}/mlruns/mlflow.db")
    exp = client.get_experiment_by_name(experiment)
    return client.search_runs([exp.experiment_id]) if exp else []


# The tests of "every core this process may use": Linux keeps a CPU affinity mask, macOS and Windows none.
needs_affinity = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="this OS keeps no CPU affinity")


@contextlib.contextmanager
def one_core():
    """The calling thread narrowed to one of its cores, as a job given one CPU of a bigger node is, then put back;
    yields the mask it had."""
    mask = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(mask)})
    try:
        yield mask
    finally:
        os.sched_setaffinity(0, mask)


# ---- a real mlflow server on 127.0.0.1 -------------------------------------------------------------------------

BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url: str, proc, timeout: float = 90) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        assert proc.poll() is None, "the server exited"
        try:
            if requests.get(url, timeout=5).status_code == 200:
                return
        except requests.RequestException:  # refused, or accepted but not answering yet on a loaded machine
            pass
        time.sleep(0.3)
    raise AssertionError(f"{url} did not answer")


def server_env(**extra) -> dict:
    """The environment of a server the tests start: MLflow's own variables only as ``extra`` gives them (MLflow
    itself sets some in the test worker, such as ``MLFLOW_TRACKING_URI`` to the last store it was given)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    return {**env, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", **extra}


def backend_store(tmp: Path, name: str = "mlflow") -> str:
    """A database (a server's backend store, an optuna study's storage): a fresh PostgreSQL database where
    SWAP_TEST_POSTGRES names a server to make it on (``postgresql+psycopg://user:password@host:port``, as
    `.ci/postgres.sh` starts one in CI), else a sqlite file in ``tmp``."""
    base = os.environ.get("SWAP_TEST_POSTGRES")
    if not base:
        return f"sqlite:///{tmp}/{name}.db"
    import uuid

    import psycopg

    name = f"{name}_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(base.replace("+psycopg", "") + "/postgres", autocommit=True) as conn:
        conn.execute(f"CREATE DATABASE {name}")
    return f"{base}/{name}"


def drop_store(store: str) -> None:
    """Drop a database `backend_store` made, once no one uses it (sqlite files go with tmp_path)."""
    if store.startswith("postgresql"):
        import psycopg

        base, name = store.rsplit("/", 1)
        with psycopg.connect(base.replace("+psycopg", "") + "/postgres", autocommit=True) as conn:
            conn.execute(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")


def start_server(tmp: Path, port: int, store: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [str(BIN / "mlflow"), "server", "--backend-store-uri", store]
        # Proxied artifacts: clients see mlflow-artifacts:/ and the server writes them here.
        + ["--artifacts-destination", str(tmp / "artifacts"), "--host", "127.0.0.1", "--port", str(port)]
        + ["--workers", "1"],
        # No job runner: MLflow 3 starts huey consumer processes for its GenAI jobs, 16 of them over this module
        # at ~3 s of CPU each, which nothing here uses.
        env=server_env(MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        wait_http(f"http://127.0.0.1:{port}/health", proc)
    except BaseException:  # a server that never answered is not left running after its test
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        raise
    return proc


# ---- the PDDL replanner in closed loop -------------------------------------------------------------------------

PDDL_MAX_STEPS = 100


def obs_of(state: world.WorldState) -> dict:
    """The learned planner's observation dict for a world state."""
    return {"cube_a": state.a, "cube_b": state.b, "gripper_full": state.held != world.NONE, "temp": state.temp}


def to_world(decision: Decision) -> tuple[int, world.Cell | None]:
    """A decision as `world.apply_action`'s (action id, place cell)."""
    action = world.ACTIONS.index(decision.action)
    if action == world.PLACE:
        return action, (decision.x, decision.y)
    assert decision.x is None and decision.y is None, decision
    return action, None


def run_episode(planner, state, rng, failures, disturb_p: float):
    """Closed loop until End or PDDL_MAX_STEPS.

    Returns the final state, whether End was said, the number of steps after which the world did not do
    what a deterministic model predicts, and the number of disturbances among them.
    """
    planner.reset()
    surprises = disturbances = 0
    for _ in range(PDDL_MAX_STEPS):
        action, cell = to_world(planner.act(obs_of(state)))
        if action == world.END:
            return state, True, surprises, disturbances
        state, event = world.apply_action(state, action, cell, rng, failures)
        assert event != Event.INVALID, f"planner chose an impossible action {action} {cell} in {state}"
        state, moved = world.disturb(state, rng, world.FailureModel(0.0, 0.0, disturb_p))
        surprises += event in (Event.PICK_SLIP, Event.MISPLACE) or moved
        disturbances += moved
    return state, False, surprises, disturbances
