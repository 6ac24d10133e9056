"""Where the test suite's CPU goes: ``python -m bench.suite_cpu [pytest arguments]`` (docs/testing.md).

Runs the suite as `make test` does (``pytest -n 2 --dist loadgroup``, plus the arguments given) with a
``sitecustomize`` on PYTHONPATH: every Python process the suite starts, and that inherits its environment, writes one
JSON line when it exits, with its argv, the libraries it had loaded and its own CPU time. Then, in the same
invocation, it measures the CPU that a ``train.py`` and an ``evaluate.py`` process spend importing their libraries,
and prints the table of docs/testing.md. A process killed by its test writes nothing, nor does one started with a
PYTHONPATH of its own (one sweep test's jobs); the counts say how many wrote. BSD process accounting (Debian's
``acct``: ``accton FILE``, then ``dump-acct FILE``) records every process that ends, killed ones too (docs/testing.md,
thirteenth round).
Set the environment as `.ci/run` does first (``SWAP_FULL_GRID=1 SWAP_GOLDEN_PORTABLE=1``, SLURM and PostgreSQL up, and
``SWAP_TEST_SLURM=1`` for its cluster).
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from src import REPO_ROOT

LOG = "SWAP_SUITE_CPU_LOG"  # where the hook appends its lines; unset, the hook does nothing
TEST_LOG = "SWAP_SUITE_CPU_TEST_LOG"  # where the plugin appends one line per test
PLUGIN_MODULE = "swap_suite_cpu_plugin"
LIBRARIES = ("lightning", "mlflow", "torch", "robosuite")
TOP_TESTS = 25
HOOK = f"""
import os
if os.environ.get({LOG!r}):
    import atexit, json, resource, sys, time
    _start, _started_as = time.time(), sys.argv[0] if sys.argv else ""

    def _log_exit():
        r = resource.getrusage(resource.RUSAGE_SELF)
        line = json.dumps({{"pid": os.getpid(), "ppid": os.getppid(), "argv": sys.argv[:3], "started_as": _started_as,
                           "test": os.environ.get("PYTEST_CURRENT_TEST", ""), "cpu_s": r.ru_utime + r.ru_stime,
                           "wall_s": time.time() - _start, "warm": "tests.warm" in sys.modules,
                           "loaded": sorted(m for m in {LIBRARIES!r} if m in sys.modules)}})
        fd = os.open(os.environ[{LOG!r}], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        os.write(fd, (line + "\\n").encode())  # one write with O_APPEND: lines of parallel processes do not mix
        os.close(fd)

    atexit.register(_log_exit)
"""
PLUGIN = f"""
import json, os, resource, time
import pytest


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    start, before = time.monotonic(), resource.getrusage(resource.RUSAGE_SELF)
    yield
    end = resource.getrusage(resource.RUSAGE_SELF)
    cpu = end.ru_utime + end.ru_stime - before.ru_utime - before.ru_stime
    line = json.dumps({{"test": item.nodeid, "worker": os.environ.get("PYTEST_XDIST_WORKER", ""), "end": time.time(),
                        "wall_s": time.monotonic() - start, "worker_cpu_s": cpu}})
    fd = os.open(os.environ[{TEST_LOG!r}], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    os.write(fd, (line + "\\n").encode())
    os.close(fd)
"""
# What each kind of entry point imports before its first line of work: torch, Lightning, MLflow and its sqlite store.
IMPORTS = {
    "train.py": "import src.training.run, src.training.entry, src.tracking.runs, mlflow.store.tracking.sqlalchemy_store",
    "evaluate.py": "import src.evaluation.run, mlflow.store.tracking.sqlalchemy_store",
}


def run_logged(cmd: list[str], log: Path, **kwargs) -> subprocess.Popen:
    """Run ``cmd`` to its end with every Python process under it logging its exit to ``log`` (one JSON object a
    line); returns the finished process (its pid tells the command's own line from its children's)."""
    hook_dir = log.parent / "hook"
    hook_dir.mkdir(exist_ok=True)
    (hook_dir / "sitecustomize.py").write_text(HOOK)
    (hook_dir / f"{PLUGIN_MODULE}.py").write_text(PLUGIN)
    path = os.pathsep.join(p for p in (str(hook_dir), os.environ.get("PYTHONPATH", "")) if p)
    plugins = ",".join(p for p in (os.environ.get("PYTEST_PLUGINS", ""), PLUGIN_MODULE) if p)
    env = {**os.environ, "PYTHONPATH": path, LOG: str(log), TEST_LOG: str(tests_log(log)), "PYTEST_PLUGINS": plugins}
    proc = subprocess.Popen(cmd, env=env, **kwargs)
    proc.wait()
    return proc


def tests_log(log: Path) -> Path:
    """Where the plugin writes its lines, beside the processes' ``log``."""
    return log.with_name(log.stem + ".tests.jsonl")


def read_log(log: Path) -> list[dict]:
    return [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []


def kind(record: dict) -> str:
    """A process's kind: ``python -c`` (multiprocessing's children among them: they take their parent's argv once
    started, so the argv at start tells them), else the name of the script or module it ran."""
    if record["started_as"] == "-c":
        return "-c (multiprocessing children and others)"
    return Path(record["argv"][0] if record["argv"] else "?").name


def import_charge(record: dict, costs: dict[str, float]) -> float:
    """The import CPU charged to a process: a train.py process's where it had loaded Lightning, an evaluate.py
    process's where it had loaded MLflow and torch without Lightning, else none (so for a child forked by the tests'
    warm start, tests/warm.py, which imported nothing); never more than its own CPU."""
    if record.get("warm"):
        return 0.0
    loaded = set(record["loaded"])
    cost = costs["train.py"] if "lightning" in loaded else costs["evaluate.py"] if {"mlflow", "torch"} <= loaded else 0
    return min(cost, record["cpu_s"])


def summarise(records: list[dict], pytest_pid: int, costs: dict[str, float]) -> dict:
    """The test workers' CPU (pytest's children that ran no test of their own: xdist's workers; pytest itself where
    it has none), and per kind of the processes the tests started, and per test that started them: count, CPU,
    import charge."""
    workers = [r for r in records if r["ppid"] == pytest_pid and not r["test"]]
    workers = workers or [r for r in records if r["pid"] == pytest_pid]
    started = [r for r in records if r["pid"] != pytest_pid and r not in workers]
    kinds: dict[str, dict] = defaultdict(lambda: {"count": 0, "cpu_s": 0.0, "with_libraries": 0, "imports_s": 0.0})
    tests: dict[str, dict] = defaultdict(lambda: {"count": 0, "cpu_s": 0.0, "imports_s": 0.0})
    for r in started:
        charge = import_charge(r, costs)
        # PYTEST_CURRENT_TEST is "<node id> (<phase>)": a fixture's processes count to the test that set it up.
        for row in (kinds[kind(r)], tests[r["test"].rsplit(" (", 1)[0] or "?"]):
            row["count"] += 1
            row["cpu_s"] += r["cpu_s"]
            row["imports_s"] += charge
        kinds[kind(r)]["with_libraries"] += charge > 0
    return {
        "workers_cpu_s": sum(r["cpu_s"] for r in workers),
        "started": len(started),
        "started_cpu_s": sum(r["cpu_s"] for r in started),
        "imports_s": sum(k["imports_s"] for k in kinds.values()),
        "kinds": dict(sorted(kinds.items(), key=lambda kv: -kv[1]["cpu_s"])),
        "tests": dict(sorted(tests.items(), key=lambda kv: -kv[1]["cpu_s"])),
    }


def waiting(test_records: list[dict], summary: dict) -> list[dict]:
    """Per test, slowest first: its wall time, its worker's CPU, its started processes' CPU, and the wall time left
    over: time its work waited (on a server, a job queue, a sleep, or for a core while the other worker's work had
    both), or spent in processes that wrote no line (killed ones, servers). It is negative where the test's
    processes ran in parallel, or where a process that served several tests was charged to the one that started it."""
    rows = []
    for t in test_records:
        procs = summary["tests"].get(t["test"], {}).get("cpu_s", 0.0)
        rows.append({**t, "processes_cpu_s": procs, "left_s": t["wall_s"] - t["worker_cpu_s"] - procs})
    return sorted(rows, key=lambda r: -r["wall_s"])


def per_worker(test_records: list[dict], started_at: float) -> dict[str, dict]:
    """Per test worker: how many tests it ran, their wall time, and when its last one ended (seconds after
    ``started_at``): a worker done long before the other shows tests packed badly across workers."""
    out: dict[str, dict] = defaultdict(lambda: {"tests": 0, "busy_s": 0.0, "last_end_s": 0.0})
    for t in test_records:
        w = out[t.get("worker", "")]
        w["tests"] += 1
        w["busy_s"] += t["wall_s"]
        w["last_end_s"] = max(w["last_end_s"], t.get("end", started_at) - started_at)
    return dict(out)


def children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def import_cpu_s(script: str, repeats: int = 3) -> list[float]:
    """The CPU seconds of ``repeats`` fresh processes that import what ``script`` imports."""
    out = []
    for _ in range(repeats):
        before = children_cpu_s()
        subprocess.run([sys.executable, "-c", IMPORTS[script]], cwd=REPO_ROOT, check=True)
        out.append(children_cpu_s() - before)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "processes.jsonl"
        start, started_at, cpu_before = time.monotonic(), time.time(), children_cpu_s()
        cmd = [sys.executable, "-m", "pytest", "-n", os.environ.get("TEST_WORKERS", "2"), "--dist", "loadgroup", *argv]
        suite = run_logged(cmd, log, cwd=REPO_ROOT)
        wall, cpu = time.monotonic() - start, children_cpu_s() - cpu_before
        records, test_records = read_log(log), read_log(tests_log(log))
    measured = {script: import_cpu_s(script) for script in IMPORTS}
    costs = {script: statistics.median(v) for script, v in measured.items()}
    s = summarise(records, suite.pid, costs)
    print(f"\nsuite: exit {suite.returncode}, {wall:.1f} s wall, {cpu:.0f} s CPU ({cpu / wall / os.cpu_count():.0%} "
          f"of {os.cpu_count()} cores)")  # fmt: skip
    for script, v in measured.items():
        print(f"imports of one {script} process: {costs[script]:.1f} s CPU (runs: {', '.join(f'{x:.1f}' for x in v)})")
    print(f"test workers: {s['workers_cpu_s']:.0f} s CPU")
    print(f"processes the tests started that exited by themselves: {s['started']}, {s['started_cpu_s']:.0f} s CPU, "
          f"of it imports {s['imports_s']:.0f} s\n")  # fmt: skip
    print("| processes | count | CPU, s | loading Lightning, or MLflow and torch | their imports, s |")
    print("|---|---|---|---|---|")
    for name, k in s["kinds"].items():
        print(f"| `{name}` | {k['count']} | {k['cpu_s']:.0f} | {k['with_libraries']} | {k['imports_s']:.0f} |")
    print(f"\nthe {TOP_TESTS} tests whose processes used the most CPU:\n")
    print("| test | processes | CPU, s | their imports, s |")
    print("|---|---|---|---|")
    for name, t in list(s["tests"].items())[:TOP_TESTS]:
        print(f"| `{name}` | {t['count']} | {t['cpu_s']:.0f} | {t['imports_s']:.0f} |")
    rows = waiting(test_records, s)
    print(f"\nthe {TOP_TESTS} slowest tests (setup, call and teardown), and where their wall time went:\n")
    print("| test | wall, s | its worker's CPU, s | its processes' CPU, s | left: waiting or unlogged, s |")
    print("|---|---|---|---|---|")
    for r in rows[:TOP_TESTS]:
        print(f"| `{r['test']}` | {r['wall_s']:.1f} | {r['worker_cpu_s']:.1f} | {r['processes_cpu_s']:.1f} | "
              f"{r['left_s']:.1f} |")  # fmt: skip
    print(
        f"\nall {len(rows)} tests: {sum(r['wall_s'] for r in rows):.0f} s of wall time in their workers; the workers' "
        f"CPU {sum(r['worker_cpu_s'] for r in rows):.0f} s, their processes' {sum(r['processes_cpu_s'] for r in rows):.0f} s, "
        f"left over {sum(r['left_s'] for r in rows):.0f} s"
    )
    for worker, w in sorted(per_worker(test_records, started_at).items()):
        print(f"worker {worker or '(pytest)'}: {w['tests']} tests, {w['busy_s']:.0f} s in tests, its last done "
              f"{w['last_end_s']:.0f} s after the start")  # fmt: skip
    return suite.returncode


if __name__ == "__main__":
    sys.exit(main())
