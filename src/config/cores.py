"""What "every core" means for ``threads: null`` and ``eval.workers: null``: the cores this process may run on."""

from __future__ import annotations

import os


def usable_cores() -> int:
    """The cores this process may run on: its CPU affinity where the OS keeps one, else every core.

    ``taskset`` and a container's cpuset narrow the affinity, as SLURM documents its ``task/affinity`` plugin, and
    ``task/cgroup`` with ``ConstrainCores=yes``, to do for a job's CPUs (not seen here: this project's cluster uses
    ``task/none``); ``os.cpu_count()`` counts the node's every core: 128 threads or arm workers on 4 cores.
    """
    if hasattr(os, "sched_getaffinity"):  # Linux; macOS and Windows keep no affinity mask here
        return len(os.sched_getaffinity(0)) or 1
    return os.cpu_count() or 1
