"""The served planner: MLflow's scoring app for a logged planner model, behind a guard on what a request may be.

``python serve.py -m models:/<name>/<version>`` loads the model with ``mlflow.pyfunc.load_model`` and answers with
the app ``mlflow models serve`` runs (``mlflow.pyfunc.scoring_server.init``), so an answer is the same from both.
The app reads a whole body before it looks at it, with no bound, and its CSV reader cannot cast the planner's
columns (typed ``Any``), so `RequestGuard` answers first, in one line and without reading what it refuses:

- a body over ``max_body_bytes``: 413, from its ``Content-Length`` before a byte of it is read, or, for a chunked
  body that names no length, as soon as what arrived passes the bound (what arrived is all it ever holds);
- a POST that is not ``application/json`` (CSV, Parquet, none, two types, a charset but UTF-8): 415;
- a body that is no JSON Python's reader reads: 400.

The app gets ``Content-Type: application/json`` as it compares it, whatever case and charset the client wrote. What
is not HTTP at all (a ``Content-Length`` that is not a whole number, a bad chunk) uvicorn answers itself, with a
plain-text 400.

The refusals have MLflow's error shape, ``{"error_code": ..., "message": ...}``, with no stack trace.
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

# An episode of 100 steps (the longest a planner model serves by default) is about 10 kB of JSON; 1 MiB leaves room
# for a client's formatting and refuses what no episode needs.
DEFAULT_MAX_BODY_BYTES = 1 << 20
SERVED_CONTENT_TYPE = "application/json"

Scope = dict[str, Any]
Receive = Callable[[], Awaitable[dict]]
Send = Callable[[dict], Awaitable[None]]


class RequestGuard:
    """An ASGI wrapper that refuses, in one line, a POST body over ``max_body_bytes`` or not JSON; it passes
    everything else to ``app`` unchanged (the body it counted is handed on as one message)."""

    def __init__(self, app: Callable, max_body_bytes: int = DEFAULT_MAX_BODY_BYTES):
        if max_body_bytes < 1:
            raise ValueError(f"max_body_bytes must be a positive number of bytes, not {max_body_bytes}")
        self.app = app
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "POST":
            await self.app(scope, receive, send)
            return
        types = [v for k, v in scope.get("headers", []) if k.lower() == b"content-type"]
        problem = _content_type_problem(types)
        if problem:
            await _refuse(send, 415, "UNSUPPORTED_MEDIA_TYPE", problem)
            return
        # MLflow's app compares the type as written: it gets the one form it takes.
        headers = [(k, v) for k, v in scope["headers"] if k.lower() != b"content-type"]
        scope = {**scope, "headers": [*headers, (b"content-type", SERVED_CONTENT_TYPE.encode())]}
        lengths = [v for k, v in headers if k.lower() == b"content-length"]
        # h11 has already refused a length that is not a whole number, or two that differ.
        if lengths and lengths[0].strip().isdigit() and int(lengths[0]) > self.max_body_bytes:
            await _refuse(send, 413, "REQUEST_TOO_LARGE", self._too_large(f"this one: {int(lengths[0])} bytes"))
            return
        chunks, size, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body_bytes:
                await _refuse(send, 413, "REQUEST_TOO_LARGE", self._too_large("this one is longer"))
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        body = b"".join(chunks)
        problem = _json_problem(body)
        if problem:
            await _refuse(send, 400, "BAD_REQUEST", problem)
            return
        handed = False

        async def replay() -> dict:
            nonlocal handed
            if handed:  # after the body, the app only waits for the client to go
                return await receive()
            handed = True
            return {"type": "http.request", "body": body, "more_body": False}

        await self.app(scope, replay, send)

    def _too_large(self, detail: str) -> str:
        return f"a request body may hold at most {self.max_body_bytes} bytes ({detail}); send one episode per POST"


def _content_type_problem(types: list[bytes]) -> str | None:
    """Why a POST's Content-Type headers are not the one JSON type served (None when they are): exactly one
    header, ``application/json`` in any case, with no parameter but ``charset=utf-8``."""
    if not types:
        return f"a request with no Content-Type is not served; send {SERVED_CONTENT_TYPE} (dataframe_split or dataframe_records)"
    if len(types) > 1:
        return f"{len(types)} Content-Type headers are not served; send one, {SERVED_CONTENT_TYPE}"
    media, *params = [part.strip() for part in types[0].decode("latin-1").split(";")]
    if media.lower() != SERVED_CONTENT_TYPE:
        return f"Content-Type {media or 'none'} is not served; send {SERVED_CONTENT_TYPE} (dataframe_split or dataframe_records)"
    for param in params:
        key, _, value = param.partition("=")
        if key.strip().lower() != "charset" or value.strip().strip('"').lower() not in ("utf-8", "utf8"):
            return f"Content-Type parameter {param!r} is not served; send {SERVED_CONTENT_TYPE} (UTF-8) with no other"
    return None


# A request is an object of columns and rows of cells, a cell at most a list of [x, y] pairs: 6 levels. Deeper
# nesting is no request, and near Python's recursion limit MLflow's own error message fails (a 500).
MAX_JSON_DEPTH = 16


def _json_problem(body: bytes) -> str | None:
    """Why the body is no JSON the scoring app can read (None when it is): read here first, as what the app's
    reader raises on some inputs (a number of over 4,300 digits, arrays nested past the recursion limit) is a
    500 with a traceback in the server's log."""
    try:
        value = json.loads(body)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        return f"the body is no JSON this server reads: {' '.join(str(exc).split())[:160]}"
    level, todo = 1, [value]
    while todo:  # breadth first, one level at a time
        todo = [v for x in todo if isinstance(x, dict | list) for v in (x.values() if isinstance(x, dict) else x)]
        todo = [x for x in todo if isinstance(x, dict | list)]
        if todo:
            level += 1
        if level > MAX_JSON_DEPTH:
            return f"the body nests deeper than {MAX_JSON_DEPTH} levels; a request needs 6 (rows of cells of [x, y])"
    return None


async def _refuse(send: Send, status: int, code: str, message: str) -> None:
    content = json.dumps({"error_code": code, "message": message}).encode()
    # Connection: close, as the body it did not read is still on its way.
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(content)).encode()),
               (b"connection", b"close")]  # fmt: skip
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": content})


def guarded_app(model_dir: str | Path, max_body_bytes: int = DEFAULT_MAX_BODY_BYTES) -> RequestGuard:
    """MLflow's scoring app for the pyfunc model in ``model_dir``, behind `RequestGuard`."""
    import mlflow.pyfunc
    from mlflow.pyfunc import scoring_server

    return RequestGuard(scoring_server.init(mlflow.pyfunc.load_model(str(model_dir))), max_body_bytes)
