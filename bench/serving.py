"""The planner served by ``serve.py`` beside `Planner.act`: one HTTP round trip per episode, and a small request's
round trip while a 50 MB body is refused."""

from __future__ import annotations

import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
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
            log_planner_model(tmp / "best.ckpt", REPO_ROOT / "src", registered_model_name="bench-planner")
        env = {
            **os.environ,
            "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
            "MLFLOW_TRACKING_URI": uri,
        }
        rows = np.tile([3, 4, 7, 1, 0, 0, 9], (10, 1)).tolist()
        body = {"dataframe_split": {"columns": list(OBS_FIELDS), "data": rows}}
        model = "models:/bench-planner/1"
        times = {}
        # The same requests to serve.py and to `mlflow models serve` (the same app without the guard), one run.
        for name, cmd in (
            ("serve.py", [sys.executable, str(REPO_ROOT / "serve.py"), "-m", model]),
            ("mlflow models serve", ["mlflow", "models", "serve", "-m", model, "--env-manager", "local"]),
        ):
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            proc = subprocess.Popen(
                [*cmd, "-p", str(port)],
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
                session = requests.Session()
                times[name] = []
                for _ in range(requests_n):
                    t0 = time.perf_counter()
                    session.post(f"{url}/invocations", json=body, timeout=30).raise_for_status()
                    times[name].append(time.perf_counter() - t0)
                if name == "serve.py":
                    refusal, during, grown = _huge_body(port, session, f"{url}/invocations", body, proc.pid)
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
    for name, took in times.items():
        record(
            "serving",
            f"{name}: one 10-step episode per POST, median / p99",
            f"{1e3 * statistics.median(took):.1f} / {1e3 * np.percentile(took, 99):.1f} ms",
            f"{requests_n} requests over loopback; untrained 3x50 LSTM",
        )
    record(
        "serving",
        "Planner.act in process, per decision, median",
        f"{1e6 * statistics.median(act):.0f} us",
        "same checkpoint; the served episode is 10 such decisions plus HTTP and JSON",
    )
    record(
        "serving",
        "serve.py: a 50 MB POST refused (413) / a small POST while a chunked 50 MB body is refused",
        f"{1e3 * refusal:.1f} / {1e3 * during:.1f} ms",
        f"the server's memory grew {grown / 1024:.1f} MiB over both; the bound is 1 MiB",
    )


def _rss_kib(pid: int) -> int:
    line = next(x for x in Path(f"/proc/{pid}/status").read_text().splitlines() if x.startswith("VmRSS:"))
    return int(line.split()[1])


def _huge_body(port: int, session, url: str, small: dict, pid: int) -> tuple[float, float, int]:
    """Seconds to a 413 for a 50 MB body with its length; a small POST's seconds while a chunked 50 MB body is on
    its way; the server's memory growth (KiB) over both."""
    before = _rss_kib(pid)

    def post(head: bytes, parts) -> None:
        with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
            s.sendall(b"POST /invocations HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n" + head + b"\r\n")
            try:
                for part in parts:
                    s.sendall(part)
            except OSError:  # refused and closed mid-body
                pass
            assert s.recv(64).split(b" ")[1] == b"413"

    piece = b" " * 2**20
    t0 = time.perf_counter()
    post(f"Content-Length: {50 * 2**20}\r\n".encode(), [piece])
    refusal = time.perf_counter() - t0
    chunks = (f"{len(piece):x}\r\n".encode() + piece + b"\r\n" for _ in range(50))
    sender = threading.Thread(target=post, args=(b"Transfer-Encoding: chunked\r\n", chunks))
    sender.start()
    t0 = time.perf_counter()
    session.post(url, json=small, timeout=30).raise_for_status()
    during = time.perf_counter() - t0
    sender.join()
    return refusal, during, _rss_kib(pid) - before
