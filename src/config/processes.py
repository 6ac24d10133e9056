"""How the project starts its worker processes (a sweep's jobs, episode workers, frame renderers)."""

from __future__ import annotations

import multiprocessing
from collections.abc import Sequence
from multiprocessing.context import BaseContext


def fresh_process_context(preload: Sequence[str] = ()) -> BaseContext:
    """A ``multiprocessing`` context whose processes start free of this process's threads, locks and GL contexts.

    Where the platform has it (Linux, macOS) that is the forkserver: one fresh interpreter, started with the first
    process, imports ``preload`` (and this program's main module) once, and every process after it is a fork of that
    interpreter, which has run nothing. Spawn, where there is no forkserver (Windows), starts each process as a new
    interpreter that imports everything again: seconds of CPU per process for torch, Lightning and MLflow
    (docs/testing.md, "Thirteenth round").

    One forkserver serves a whole process, started with the first ``preload`` asked for; a later, different list
    changes nothing, and its processes import what they need themselves."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["__main__", *preload])
    return ctx
