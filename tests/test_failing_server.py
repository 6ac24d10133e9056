"""A tracking server that fails every request (HTTP 500) or accepts connections and never answers: train.py and
evaluate.py end with one line whose advice matches what exists, within a bounded time. The servers are small HTTP
servers on 127.0.0.1 standing in for a broken MLflow server (a real one cannot be made to fail this way on demand)."""

from __future__ import annotations

import http.server
import socket
import threading
import time

import pytest

from src.evaluation.run import run_evaluation
from src.tracking.store import FIRST_ANSWER_TIMEOUT_S, TrackingServerUnavailable
from src.training.run import run_training
from tests.helpers import compose_eval, compose_train, free_port


class _Failing(http.server.BaseHTTPRequestHandler):
    def _answer(self):
        length = int(self.headers.get("Content-Length") or 0)
        if length:
            self.rfile.read(length)
        body = b'{"error_code": "INTERNAL_ERROR", "message": "the backend store is gone"}'
        self.send_response(500)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    do_GET = do_POST = do_PATCH = do_DELETE = _answer

    def log_message(self, *args):
        pass


@pytest.fixture
def failing_server(monkeypatch):
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")  # MLflow's retries would only repeat the 500
    server = http.server.ThreadingHTTPServer(("127.0.0.1", free_port()), _Failing)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()


@pytest.fixture
def silent_server():
    """Accepts every connection and never sends a byte."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(16)
    held, stop = [], threading.Event()

    def accept():
        listener.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(listener.accept()[0])
            except OSError:
                continue

    threading.Thread(target=accept, daemon=True).start()
    yield f"http://127.0.0.1:{listener.getsockname()[1]}"
    stop.set()
    for conn in held:
        conn.close()
    listener.close()


def test_a_server_answering_500_ends_training_in_one_line(tmp_path, failing_server):
    cfg = compose_train(["debug=tiny", f"logger.tracking_uri={failing_server}"], tmp_path)
    with pytest.raises(TrackingServerUnavailable) as info:
        run_training(cfg)
    line = str(info.value)
    assert "failed (HTTP 500: INTERNAL_ERROR: the backend store is gone)" in line and "\n" not in line
    assert "no run was started" in line and "resume=true" not in line


def test_a_server_answering_500_ends_an_evaluation_in_one_line(tmp_path, failing_server, tiny_checkpoint):
    cfg = compose_eval([f"checkpoint={tiny_checkpoint}", "eval.episodes=2", "eval.baselines=[]"], tmp_path)
    cfg.logger.tracking_uri = failing_server
    with pytest.raises(TrackingServerUnavailable, match=r"failed \(HTTP 500: .*no run was started"):
        run_evaluation(cfg)


@pytest.mark.slow
def test_a_server_that_never_answers_ends_training_within_the_documented_timeout(tmp_path, silent_server):
    cfg = compose_train(["debug=tiny", f"logger.tracking_uri={silent_server}"], tmp_path)
    start = time.monotonic()
    with pytest.raises(TrackingServerUnavailable, match=rf"did not answer within {FIRST_ANSWER_TIMEOUT_S} s"):
        run_training(cfg)
    assert time.monotonic() - start < FIRST_ANSWER_TIMEOUT_S + 5
    assert not (tmp_path / "cache").exists(), "given up before any data"
