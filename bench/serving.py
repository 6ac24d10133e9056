"""The planner served by ``mlflow models serve`` beside `Planner.act`: one HTTP round trip per episode."""

from __future__ import annotations

import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import Recorder
from src import REPO_ROOT

GROUPS = ("serving",)


def _checkpoint(path: Path) -> None:
    """An untrained 3x50 planner in train.py's checkpoint format (latency does not depend on the weights)."""
    import torch

    from src.data.encoding import DiscreteEncoder
    from src.models.networks import RecurrentNet
    from src.models.spec import SPEC_KEY, make_spec

    enc = DiscreteEncoder(10)
    net = RecurrentNet(enc.input_size, 10)
    net_config = {"input_size": enc.input_size, "grid_size": 10, "cell": "lstm", "hidden_size": 50, "num_layers": 3}
    spec = make_spec(enc.config(), net_config, None)
    torch.save({"state_dict": {f"net.{k}": v for k, v in net.state_dict().items()}, SPEC_KEY: spec}, path)


def run(record: Recorder, requests_n: int = 200) -> None:
    import mlflow
    import requests

    from src.policies.lstm import Planner
    from src.policies.serving import log_planner_model
    from src.task.world import OBS_FIELDS

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        _checkpoint(tmp / "best.ckpt")
        uri = f"sqlite:///{tmp}/mlflow.db"
        mlflow.set_tracking_uri(uri)
        with mlflow.start_run():
            info = log_planner_model(tmp / "best.ckpt", REPO_ROOT / "src")
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        env = {
            **os.environ,
            "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
            "MLFLOW_TRACKING_URI": uri,
        }
        proc = subprocess.Popen(
            [
                "mlflow",
                "models",
                "serve",
                "-m",
                info.model_uri,
                "--env-manager",
                "local",
                "-h",
                "127.0.0.1",
                "-p",
                str(port),
            ],
            env=env,
            cwd=tmp,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        try:
            url = f"http://127.0.0.1:{port}"
            for _ in range(600):
                try:
                    if requests.get(f"{url}/ping", timeout=1).status_code == 200:
                        break
                except requests.ConnectionError:
                    time.sleep(0.2)
            rows = np.tile([3, 4, 7, 1, 0, 0, 9], (10, 1)).tolist()
            body = {"dataframe_split": {"columns": list(OBS_FIELDS), "data": rows}}
            session = requests.Session()
            times = []
            for _ in range(requests_n):
                t0 = time.perf_counter()
                session.post(f"{url}/invocations", json=body, timeout=30).raise_for_status()
                times.append(time.perf_counter() - t0)
        finally:
            os.killpg(proc.pid, 15)
            proc.wait(timeout=30)
        planner = Planner.from_checkpoint(tmp / "best.ckpt")
        obs = {"cube_a": (3, 4), "cube_b": (7, 1), "gripper_full": False, "temp": (0, 9)}
        act = []
        for _ in range(2000):
            t0 = time.perf_counter()
            planner.act(obs)
            act.append(time.perf_counter() - t0)
    record(
        "serving",
        "mlflow models serve: one 10-step episode per POST, median / p99",
        f"{1e3 * statistics.median(times):.1f} / {1e3 * np.percentile(times, 99):.1f} ms",
        f"{requests_n} requests over loopback; untrained 3x50 LSTM",
    )
    record(
        "serving",
        "Planner.act in process, per decision, median",
        f"{1e6 * statistics.median(act):.0f} us",
        "same checkpoint; the served episode is 10 such decisions plus HTTP and JSON",
    )
