"""MLflow as its users meet it: a real tracking server on 127.0.0.1, a registered model, serving."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import requests
from omegaconf import open_dict

from tests.helpers import (
    REPO,
    backend_store,
    compose_train,
    drop_store,
    free_port,
    server_env,
    start_server,
    wait_http,
)

# A real mlflow server and real training runs; one test worker takes them all, so that the server and the run
# trained against it (module fixtures) are made once.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("mlflow-server")]


MODEL = "swap-planner-test"
RUN_SPECIFIC = ("dirpath", "default_root_dir", "cache_dir", "output_dir", "paths/", "logger/", "resume", "ckpt_path")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("server")
    port = free_port()
    store = backend_store(tmp)
    proc = start_server(tmp, port, store)
    try:
        yield f"http://127.0.0.1:{port}", tmp
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
        drop_store(store)


@pytest.fixture(scope="module")
def trained(server):
    """A tiny training run on the server, registering its planner, run in this process into ``tmp/run``."""
    from src.training.run import run_training

    uri, tmp = server
    overrides = ["debug=tiny", f"logger.tracking_uri={uri}", "logger.experiment_name=served",
                 f"logger.register_model={MODEL}"]  # fmt: skip
    cfg = compose_train(overrides, tmp)
    with open_dict(cfg):
        cfg.paths.output_dir = str(tmp / "run")
    run_training(cfg)
    return uri, tmp


def _api(uri: str, path: str, **params) -> dict:
    r = requests.get(f"{uri}/api/2.0/mlflow/{path}", params=params, timeout=30)
    assert r.status_code == 200, r.text
    return r.json()


@pytest.mark.slow
def test_a_run_on_a_tracking_server_records_what_the_ui_shows(trained):
    uri, tmp = trained
    exp = _api(uri, "experiments/get-by-name", experiment_name="served")["experiment"]
    assert {"key": "mlflow.experimentKind", "value": "custom_model_development"} in exp["tags"]
    # Every artifact on the server, through its proxy; none on the client (its mlruns/ holds no artifact).
    assert exp["artifact_location"].startswith("mlflow-artifacts:"), exp["artifact_location"]
    on_server = {p.name for p in (tmp / "artifacts").rglob("*") if p.is_file()}
    assert {"best.ckpt", "config.yaml", "fig6a_action_accuracy.png", "MLmodel"} <= on_server, sorted(on_server)
    assert not [p for p in (tmp / "mlruns").rglob("*") if p.is_file() and "artifacts" in p.parts]
    r = requests.post(f"{uri}/api/2.0/mlflow/runs/search", json={"experiment_ids": [exp["experiment_id"]]}, timeout=30)
    (run,) = r.json()["runs"]
    assert run["info"]["status"] == "FINISHED"
    params = {p["key"] for p in run["data"]["params"]}
    assert {"data/n_train", "model/net/hidden_size", "seed"} <= params
    assert not [p for p in params if any(s in p for s in RUN_SPECIFIC)], "per-run paths are not params"

    inputs = run["inputs"]["dataset_inputs"]
    by_context = {
        next(t["value"] for t in i["tags"] if t["key"] == "mlflow.data.context"): i["dataset"] for i in inputs
    }
    assert set(by_context) == {"train", "val", "test", "long"}
    cache_keys = {p.stem for p in (tmp / "cache").glob("*.npz")}
    assert {d["digest"] for d in by_context.values()} == cache_keys, "digest = the cache key of each split"
    profile = __import__("json").loads(by_context["train"]["profile"])
    assert profile["episodes"] == 32 and sum(profile["length_histogram"].values()) == 32
    assert {"pick_slip", "misplace"} <= set(profile)

    arts = requests.get(
        f"{uri}/api/2.0/mlflow/artifacts/list", params={"run_id": run["info"]["run_id"], "path": "figures"}, timeout=30
    ).json()
    assert {Path(f["path"]).name for f in arts["files"]} == {
        "fig6a_action_accuracy.png",
        "fig6b_argument_accuracy.png",
        "fig7a_action_loss.png",
        "fig7b_argument_loss.png",
    }
    models = requests.post(
        f"{uri}/api/2.0/mlflow/logged-models/search", json={"experiment_ids": [exp["experiment_id"]]}, timeout=30
    ).json()
    assert [m["info"]["name"] for m in models["models"]] == ["planner"]
    version = _api(uri, "model-versions/get", name=MODEL, version="1")["model_version"]
    tags = {t["key"]: t["value"] for t in version.get("tags", [])}
    assert "val/action_acc" in tags and version["run_id"] == run["info"]["run_id"]


def _episode_observations(seed: int = 3) -> pd.DataFrame:
    from src.data.generator import run_expert_episode
    from src.task.world import OBS_FIELDS, FailureModel

    ep = run_expert_episode(10, np.random.default_rng(seed), FailureModel(0.3, 0.3, 0.0))
    return pd.DataFrame(ep.obs.astype(np.int64), columns=list(OBS_FIELDS))


def _planner_decisions(planner, frame: pd.DataFrame) -> list[tuple]:
    planner.reset()
    out = []
    for ax, ay, bx, by, grip, tx, ty in frame.itertuples(index=False):
        d = planner.act({"cube_a": (ax, ay), "cube_b": (bx, by), "gripper_full": bool(grip), "temp": (tx, ty)})
        out.append((d.action, -1 if d.x is None else d.x, -1 if d.y is None else d.y))
    return out


@pytest.mark.slow
def test_the_registered_model_decides_as_planner_act(trained, tmp_path, monkeypatch):
    import mlflow

    from src.policies.lstm import Planner

    uri, tmp = trained
    monkeypatch.chdir(tmp_path)  # resolving models:/ must not create a store in the working directory
    frame = _episode_observations()
    client = mlflow.MlflowClient(uri, registry_uri=uri)
    client.set_registered_model_alias(MODEL, "champion", "1")
    # Our resolution first, with MLflow's process-wide URIs pointing elsewhere (the default ./mlruns).
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path}/elsewhere.db")
    mlflow.set_registry_uri(f"sqlite:///{tmp_path}/elsewhere.db")
    decided = {
        ref: _planner_decisions(Planner.from_checkpoint(ref, tracking_uri=uri), frame)
        for ref in (f"models:/{MODEL}/1", f"models:/{MODEL}@champion", str(tmp / "run" / "checkpoints" / "best.ckpt"))
    }
    assert not (tmp_path / "mlflow.db").exists()
    mlflow.set_tracking_uri(uri)
    mlflow.set_registry_uri(uri)
    model = mlflow.pyfunc.load_model(f"models:/{MODEL}/1")
    got = [tuple(r) for r in model.predict(frame).itertuples(index=False)]
    for ref, decisions in decided.items():
        assert decisions == got, ref


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for process {pid}")


def _raw_post(port: int, head: str, body_parts) -> tuple[int, dict]:
    """A POST written by hand (a length it never sends in full, a chunked body); the status and JSON answered."""
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.sendall(f"POST /invocations HTTP/1.1\r\nHost: 127.0.0.1\r\n{head}\r\n".encode())
        try:
            for part in body_parts:
                s.sendall(part)
        except (BrokenPipeError, ConnectionResetError):  # refused and closed while the body was on its way
            pass
        answer = b""
        while chunk := s.recv(65536):  # a refusal closes the connection after its answer
            answer += chunk
    status = int(answer.split(b" ", 2)[1])
    return status, json.loads(answer.split(b"\r\n\r\n", 1)[1])


@pytest.mark.slow
def test_serve_py_answers_an_episode_and_refuses_what_it_must(trained):
    """serve.py answers a registered planner's episode as Planner.act decides it; what Planner.act refuses is a
    one-line 400; a body over the bound is a 413 before it is read (with a length, or chunked, 50 MB), while a small
    request is answered; CSV is a one-line 415; the server's memory does not grow with the refused bodies."""
    from src.policies.lstm import Planner

    uri, tmp = trained
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, str(REPO / "serve.py"), "-m", f"models:/{MODEL}/1", "-p", str(port)],
        cwd=tmp,
        env=server_env(MLFLOW_TRACKING_URI=uri),
        stdout=subprocess.DEVNULL,
        stderr=(tmp / "serve.log").open("w"),
        start_new_session=True,
    )
    url = f"http://127.0.0.1:{port}/invocations"
    try:
        try:
            wait_http(f"http://127.0.0.1:{port}/ping", proc, timeout=120)
        except AssertionError as e:
            raise AssertionError(f"{e}: {(tmp / 'serve.log').read_text()[-3000:]}") from None
        frame = _episode_observations(seed=5)
        episode = {"dataframe_split": {"columns": list(frame.columns), "data": frame.values.tolist()}}
        r = requests.post(url, timeout=30, json=episode)
        assert r.status_code == 200, r.text
        served = [(p["action"], p["x"], p["y"]) for p in r.json()["predictions"]]
        want = _planner_decisions(Planner.from_checkpoint(tmp / "run" / "checkpoints" / "best.ckpt"), frame)
        assert served == want and len(served) == len(frame)

        # What Planner.act refuses, the served model refuses: 400, the one-line reason as the message, no trace.
        good = frame.values.tolist()
        bad_requests = {
            "gripper_full": [[*good[0][:4], 5, *good[0][5:]]],
            "must be an integer": [[3.5, *good[0][1:]]],
            "off the grid": [[-1, *good[0][1:]]],
            "one cell": [[*good[0][:2], *good[0][:2], *good[0][4:]]],
            "at most": [good[0]] * 5_000,
        }
        for words, rows in bad_requests.items():
            r = requests.post(url, timeout=60, json={"dataframe_split": {"columns": list(frame.columns), "data": rows}})
            body = r.json()
            assert r.status_code == 400 and words in body["message"], (words, r.status_code, r.text[:2000])
            assert "\n" not in body["message"] and "stack_trace" not in body, (words, r.text[:2000])
            assert len(body["message"]) < 300, (words, body["message"])

        rss_before = _rss_kib(proc.pid)
        big = 50 * 2**20
        status, body = _raw_post(port, f"Content-Type: application/json\r\nContent-Length: {big}\r\n",
                                 [b" " * 2**20] * 8)  # fmt: skip
        assert status == 413 and "at most 1048576 bytes" in body["message"] and "stack_trace" not in body, body

        # A chunked 50 MB body names no length: refused once what arrived passes the bound. A small request is
        # answered while it is on its way.
        def chunked():
            piece = b" " * 2**20
            for _ in range(50):
                yield f"{len(piece):x}\r\n".encode() + piece + b"\r\n"
            yield b"0\r\n\r\n"

        refused = {}
        sender = threading.Thread(
            target=lambda: refused.update(
                answer=_raw_post(port, "Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n", chunked())
            )
        )
        sender.start()
        r = requests.post(url, timeout=30, json=episode)
        sender.join(timeout=60)
        assert r.status_code == 200 and [(p["action"], p["x"], p["y"]) for p in r.json()["predictions"]] == want
        assert refused["answer"][0] == 413, refused
        assert _rss_kib(proc.pid) - rss_before < 32 * 1024, (rss_before, _rss_kib(proc.pid))

        for ctype in ("text/csv", "application/x-parquet"):
            r = requests.post(url, timeout=30, data=b"ax,ay\n1,2\n", headers={"Content-Type": ctype})
            assert r.status_code == 415 and r.json()["message"].startswith(f"Content-Type {ctype} is not served")
            assert "stack_trace" not in r.json() and "\n" not in r.json()["message"]
        # The one JSON type in any case, with a UTF-8 charset, is MLflow's application/json; anything else is a 415,
        # two Content-Type headers too (MLflow would read the first, a check the last).
        payload = json.dumps(episode).encode()
        r = requests.post(url, timeout=30, data=payload, headers={"Content-Type": "Application/JSON; charset=UTF-8"})
        assert r.status_code == 200 and [(p["action"], p["x"], p["y"]) for p in r.json()["predictions"]] == want
        r = requests.post(url, timeout=30, data=payload, headers={"Content-Type": "application/json; charset=latin-1"})
        assert r.status_code == 415 and "charset=latin-1" in r.json()["message"], r.text
        status, body = _raw_post(port, f"Content-Type: text/csv\r\nContent-Type: application/json\r\n"
                                 f"Content-Length: {len(payload)}\r\n", [payload])  # fmt: skip
        assert status == 415 and "2 Content-Type headers" in body["message"] and "stack_trace" not in body, body
        # JSON that Python's reader refuses (a number of 5,000 digits) is a one-line 400, not MLflow's 500.
        huge_number = json.dumps(episode).replace("[[", "[[" + "9" * 5000 + ", ", 1).encode()
        r = requests.post(url, timeout=30, data=huge_number, headers={"Content-Type": "application/json"})
        assert r.status_code == 400 and "no JSON" in r.json()["message"] and "\n" not in r.json()["message"], r.text
        # A cell nested near Python's recursion limit (MLflow's error message about it fails, a 500) is a 400 too.
        deep = json.dumps(episode).replace("[[", "[[" + "[" * 973 + "]" * 973 + ", ", 1).encode()
        r = requests.post(url, timeout=30, data=deep, headers={"Content-Type": "application/json"})
        assert r.status_code == 400 and "nests deeper" in r.json()["message"], r.text
        r = requests.post(url, timeout=30, json=episode)
        assert r.status_code == 200 and [(p["action"], p["x"], p["y"]) for p in r.json()["predictions"]] == want
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=30)


def test_serve_py_refuses_a_model_it_cannot_serve_in_one_line(trained, tmp_path):
    uri, _ = trained
    not_a_db = tmp_path.parent / f"{tmp_path.name}-notes.txt"
    not_a_db.write_text("not a database\n")
    busy = socket.create_server(("127.0.0.1", 0))  # a port in use
    other_db = tmp_path.parent / f"{tmp_path.name}-other.db"  # an SQLite database, not MLflow's
    with contextlib.closing(sqlite3.connect(other_db)) as db, db:
        db.execute("CREATE TABLE t (x)")
    other_before = other_db.read_bytes()
    for args, words in (
        (["-m", str(tmp_path)], "is no model"),
        (["-m", "models:/nosuch/1", "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"], "no MLflow store at"),
        (["-m", f"models:/{MODEL}/7", "--tracking-uri", uri], "no such registered model"),
        (["-m", str(tmp_path), "--max-body-bytes", "0"], "--max-body-bytes must be a positive"),
        (["-m", str(tmp_path), "--port", "x"], "invalid int value"),
        (["-m", f"models:/{MODEL}/1", "--tracking-uri", f"sqlite:///{not_a_db}"], "no MLflow store at"),
        (["-m", f"models:/{MODEL}/1", "--tracking-uri", f"sqlite:///{other_db}"], "no MLflow store at"),
        (["-m", f"models:/{MODEL}/1", "--tracking-uri", f"http://127.0.0.1:{free_port()}"], "did not answer"),
        (["-m", f"models:/{MODEL}/1", "--tracking-uri", uri, "-p", str(busy.getsockname()[1])], "cannot listen on"),
    ):
        done = subprocess.run([sys.executable, str(REPO / "serve.py"), *args], capture_output=True, text=True,
                              cwd=tmp_path, timeout=120)  # fmt: skip
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1 and words in lines[0], (args, done.stderr)
    busy.close()
    assert not any(tmp_path.iterdir())  # no store made to look in
    assert not_a_db.read_text() == "not a database\n" and other_db.read_bytes() == other_before


_RACE = """
import os, sys, time, traceback
import numpy as np
from mlflow.tracking import MlflowClient
from src.tracking.datasets import log_splits


def log_every_split(uri, run_id, start):
    client = MlflowClient(uri)
    while time.time() < start:
        time.sleep(0.001)
    for k in range(6):  # six splits, each new to the store, logged by every process at about the same time
        split = {"features": np.zeros((2, 3, 7), dtype=np.int16), "settings": {"k": k}, "digest": f"d{k:015d}",
                 "profile": {"episodes": 2}}
        log_splits(client, run_id, {f"long{k}": split})


# One process per run, forked once the imports are done (one import, not six), all starting at once.
uri, run_ids = sys.argv[1], sys.argv[2:]
start = time.time() + 2.0
pids = []
for run_id in run_ids:
    pid = os.fork()
    if pid == 0:
        try:
            log_every_split(uri, run_id, start)
        except BaseException:
            traceback.print_exc()
            sys.stderr.flush()
            os._exit(1)
        os._exit(0)
    pids.append(pid)
sys.exit(sum(os.waitpid(pid, 0)[1] != 0 for pid in pids))
"""


@pytest.mark.parametrize("store", ["sqlite", "server"])
def test_parallel_jobs_logging_the_same_split_all_succeed(tmp_path, store, request):
    """Sweep jobs share the long split; MLflow's insert-if-missing races between processes (a CI failure on the
    sqlite file, and another on a server over PostgreSQL, whose unique-key error reads differently)."""
    from mlflow.tracking import MlflowClient

    from src.tracking.store import ensure_experiment

    if store == "sqlite":
        uri = f"sqlite:///{tmp_path}/mlflow.db"
    else:  # this module's tracking server, on the backend store the server tests use (PostgreSQL in CI)
        uri = request.getfixturevalue("server")[0]
    # An experiment of this test's own: the splits are new to the store, whatever else it holds.
    exp = ensure_experiment(uri, "race", None if store == "server" else str(tmp_path / "artifacts"))
    client = MlflowClient(uri)
    runs = [client.create_run(exp).info.run_id for _ in range(6)]
    race = subprocess.run(
        [sys.executable, "-c", _RACE, uri, *runs],
        cwd=REPO,
        env=server_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert race.returncode == 0, f"{race.returncode} of the 6 processes failed: {race.stderr[-3000:]}"
    for rid in runs:
        names = {d.dataset.name for d in client.get_run(rid).inputs.dataset_inputs}
        assert names == {f"long{k}" for k in range(6)}


def test_closing_after_a_server_error_skips_a_server_that_is_gone(server):
    """Lightning closes the logger when fit fails (``finalize("failed")``). After a failure that came from the
    tracking server, the logger sends nothing where the server's ``/health`` gets no answer (each closing request
    would wait out its retries), and closes the run FAILED where it answers. The runs live on this module's real
    server; where the closing looks for the server (the logger's ``tracking_uri``) is pointed at a port where
    nothing listens to stand for a server that went away."""
    from mlflow.tracking import MlflowClient

    from src.tracking.logger import EpochMLFlowLogger

    uri, _ = server
    status = {}
    for case, looked_up in (("gone", f"http://127.0.0.1:{free_port()}"), ("answers", uri)):
        logger = EpochMLFlowLogger(experiment_name="closing", tracking_uri=uri)
        run_id = logger.run_id  # the run, made on the live server
        logger.tracking_uri = looked_up
        try:
            raise requests.exceptions.ConnectionError("the tracking server stopped answering")
        except requests.exceptions.ConnectionError:
            logger.finalize("failed")
        status[case] = MlflowClient(uri).get_run(run_id).info.status
    assert status == {"gone": "RUNNING", "answers": "FAILED"}


@pytest.mark.slow
def test_a_server_dying_mid_training_is_one_line_and_resume_completes(tmp_path):
    """The tracking server killed between two epochs: train.py ends in one line naming the server, exit 1, within
    minutes, within its bounded retries, never a hang; with the server back, resume=true completes the same run,
    every epoch logged once."""
    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    args = [
        sys.executable,
        "train.py",
        "debug=tiny",
        "data.n_train=1000",  # epochs of about a second: time to kill the server between two
        "trainer.max_epochs=5",
        "logger.system_metrics=false",
        f"logger.tracking_uri={uri}",
        "logger.experiment_name=dies",
        f"hydra.run.dir={tmp_path}/run",
        f"paths.mlruns_dir={tmp_path}/mlruns",
        f"paths.cache_dir={tmp_path}/cache",
        f"paths.resume_search_dirs=[{tmp_path}]",
    ]
    store = backend_store(tmp_path)
    server = start_server(tmp_path, port, store)
    train = subprocess.Popen(args, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        run_id = None
        while time.monotonic() < deadline and train.poll() is None:
            r = requests.post(f"{uri}/api/2.0/mlflow/runs/search", json={"experiment_ids": ["1"]}, timeout=30)
            runs = r.json().get("runs", []) if r.status_code == 200 else []
            if runs and any(m["key"] == "val/loss" for m in runs[0]["data"].get("metrics", [])):
                run_id = runs[0]["info"]["run_id"]
                break
            time.sleep(0.5)
        assert run_id is not None, "no epoch was logged"
        os.killpg(server.pid, signal.SIGKILL)
        server.wait(timeout=30)
        t0 = time.monotonic()
        _, stderr = train.communicate(timeout=240)
        lines = [x for x in stderr.splitlines() if x.strip() and not x.startswith(("[", "INFO", "WARNING"))]
        assert train.returncode == 1, stderr[-3000:]
        assert lines[-1].startswith(f"error: the tracking server {uri} stopped answering"), stderr[-3000:]
        assert "Traceback" not in stderr
        assert time.monotonic() - t0 < 180
    finally:
        if train.poll() is None:
            train.kill()
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGKILL)
    server = start_server(tmp_path, port, store)
    try:
        from src.training.run import run_training

        run_training(compose_train([*args[2:], "resume=true"], tmp_path))  # in this process
        run = _api(uri, "runs/get", run_id=run_id)["run"]
        assert run["info"]["status"] == "FINISHED"
        history = _api(uri, "metrics/get-history", run_id=run_id, metric_key="val/loss")["metrics"]
        assert sorted(m["step"] for m in history) == list(range(5)), "every epoch once"
    finally:
        os.killpg(server.pid, signal.SIGKILL)
        server.wait(timeout=30)
        drop_store(store)
