"""Serve a registered planner over HTTP: ``python serve.py -m models:/<name>/<version> [-p 5001]``.

The answers are those of ``mlflow models serve`` (the same scoring app, docs/tracking.md); in front of it a guard
refuses, in one line, a body over ``--max-body-bytes`` before reading it and a request that is not JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

from src.config.errors import EXIT_CONFIG_ERROR


class _OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:
        self.exit(EXIT_CONFIG_ERROR, f"error: {message} (python serve.py --help lists the options)\n")


def _fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    sys.exit(EXIT_CONFIG_ERROR)


def main(argv: list[str] | None = None) -> None:
    from src.policies.server import DEFAULT_MAX_BODY_BYTES

    p = _OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "-m",
        "--model",
        required=True,
        help="models:/<name>/<version>, models:/<name>@<alias>, or a directory holding an MLmodel",
    )
    p.add_argument("-H", "--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("-p", "--port", type=int, default=5001, help="port (default 5001)")
    p.add_argument(
        "--max-body-bytes",
        type=int,
        default=DEFAULT_MAX_BODY_BYTES,
        help=f"the largest request body answered (default {DEFAULT_MAX_BODY_BYTES}: 1 MiB)",
    )
    p.add_argument(
        "--limit-concurrency",
        type=int,
        default=64,
        help="connections open at once; more are answered 503 (default 64)",
    )
    p.add_argument(
        "--tracking-uri",
        default=None,
        help="the store models:/ is read from (default: MLFLOW_TRACKING_URI, else mlruns/mlflow.db)",
    )
    args = p.parse_args(argv)
    if args.max_body_bytes < 1:
        _fail(f"--max-body-bytes must be a positive number of bytes, not {args.max_body_bytes}")
    if args.limit_concurrency < 1:
        _fail(f"--limit-concurrency must be at least 1, not {args.limit_concurrency}")
    if not args.host.strip():
        _fail("--host must be an address to listen on, such as 127.0.0.1 or 0.0.0.0")
    if not 0 < args.port < 65536:
        _fail(f"--port must be between 1 and 65535, not {args.port}")

    import logging

    from src.policies.checkpoint import download_registered_model
    from src.policies.checkpoint_path import CheckpointError
    from src.tracking.store import DEFAULT_TRACKING_URI, TrackingServerUnavailable, check_server_answers, sqlite_path

    # MLflow's download progress bars and its INFO and WARNING lines while the model is fetched and loaded are not
    # the start-up's to print; once serving, the scoring app's warnings about requests go to the log.
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "ERROR")
    uri = args.tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_TRACKING_URI
    if args.model.startswith("models:/"):
        store = sqlite_path(uri)
        if store is not None and not _is_mlflow_store(store):  # MLflow would make its tables in it to look in
            _fail(f"no MLflow store at {store}: pass --tracking-uri (or MLFLOW_TRACKING_URI) of the store that holds "
                  f"{args.model}")  # fmt: skip
        try:
            check_server_answers(uri)
        except TrackingServerUnavailable as exc:
            _fail(f"the tracking server {uri} did not answer ({type(exc.__cause__).__name__}); start it or pass "
                  "another --tracking-uri")  # fmt: skip
        _check_listen(args.host, args.port)
        try:
            model_dir = download_registered_model(args.model, uri)
        except CheckpointError as exc:
            _fail(" ".join(str(exc).split())[:400])
    else:
        model_dir = Path(args.model)
        if not (model_dir / "MLmodel").is_file():
            _fail(f"{args.model!r} is no model: pass models:/<name>/<version>, models:/<name>@<alias>, or a "
                  "directory holding an MLmodel file")  # fmt: skip
        _check_listen(args.host, args.port)
    import uvicorn

    from src.policies.server import guarded_app

    try:
        app = guarded_app(model_dir, args.max_body_bytes)
    except Exception as exc:  # MLflow raises several types for a model it cannot load
        _fail(f"{args.model!r} could not be loaded as a planner model: {' '.join(str(exc).split())[:300]}")
    print(f"serving {args.model} on http://{args.host}:{args.port}/invocations", file=sys.stderr, flush=True)
    logging.getLogger("mlflow").setLevel(logging.WARNING)
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning", limit_concurrency=args.limit_concurrency)


def _check_listen(host: str, port: int) -> None:
    """Before anything is fetched or loaded: a port in use, or an address not this machine's, is one line."""
    import socket

    try:
        with socket.create_server((host, port)):
            pass
    except OSError as exc:
        reason = os.strerror(exc.errno) if exc.errno and exc.errno > 0 else (exc.strerror or exc)
        _fail(f"cannot listen on {host}:{port}: {reason}")


def _is_mlflow_store(path: Path) -> bool:
    """Whether ``path`` is an SQLite database holding MLflow's tables (opened read-only: nothing is written)."""
    import sqlite3

    try:
        with path.open("rb") as f:
            if f.read(16) != b"SQLite format 3\x00":
                return False
        with contextlib.closing(sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)) as db:
            names = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    except (OSError, sqlite3.Error):
        return False
    from src.config.sweeps import MLFLOW_TABLES

    return MLFLOW_TABLES <= names


if __name__ == "__main__":
    main()
