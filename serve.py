"""Serve a registered planner over HTTP: ``python serve.py -m models:/<name>/<version> [-p 5001]``.

The answers are those of ``mlflow models serve`` (the same scoring app, docs/tracking.md); in front of it a guard
refuses, in one line, a body over ``--max-body-bytes`` before reading it and a request that is not JSON.
"""

from __future__ import annotations

import argparse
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
        "--tracking-uri",
        default=None,
        help="the store models:/ is read from (default: MLFLOW_TRACKING_URI, else mlruns/mlflow.db)",
    )
    args = p.parse_args(argv)  # fmt: skip
    if args.max_body_bytes < 1:
        _fail(f"--max-body-bytes must be a positive number of bytes, not {args.max_body_bytes}")
    if not 0 < args.port < 65536:
        _fail(f"--port must be between 1 and 65535, not {args.port}")

    from src.policies.checkpoint import download_registered_model
    from src.policies.checkpoint_path import CheckpointError
    from src.tracking.store import DEFAULT_TRACKING_URI, sqlite_path

    uri = args.tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_TRACKING_URI
    if args.model.startswith("models:/"):
        store = sqlite_path(uri)
        if store is not None and not store.is_file():  # MLflow would create an empty store to look in
            _fail(f"no MLflow store at {store}: pass --tracking-uri (or MLFLOW_TRACKING_URI) of the store that holds "
                  f"{args.model}")  # fmt: skip
        try:
            model_dir = download_registered_model(args.model, uri)
        except CheckpointError as exc:
            _fail(" ".join(str(exc).split())[:400])
    else:
        model_dir = Path(args.model)
        if not (model_dir / "MLmodel").is_file():
            _fail(f"{args.model!r} is no model: pass models:/<name>/<version>, models:/<name>@<alias>, or a "
                  "directory holding an MLmodel file")  # fmt: skip

    import uvicorn

    from src.policies.server import guarded_app

    try:
        app = guarded_app(model_dir, args.max_body_bytes)
    except Exception as exc:  # MLflow raises several types for a model it cannot load
        _fail(f"{args.model!r} could not be loaded as a planner model: {' '.join(str(exc).split())[:300]}")
    print(f"serving {args.model} on http://{args.host}:{args.port}/invocations", file=sys.stderr, flush=True)
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning")


if __name__ == "__main__":
    main()
