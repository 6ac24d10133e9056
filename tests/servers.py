"""A real ``mlflow server`` on 127.0.0.1 for the tests: its backend store (PostgreSQL where SWAP_TEST_POSTGRES names
one, as CI's `.ci/postgres.sh` does; sqlite otherwise) and proxied artifacts (``--artifacts-destination``)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import requests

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
