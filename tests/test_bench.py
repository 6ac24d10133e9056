"""bench's table writer: a partial re-run replaces only its own groups and records every run."""

from __future__ import annotations

import sys

import pytest

from bench.__main__ import BENCHES
from bench.common import Recorder, Row
from bench.markdown import write_markdown

EVERY_QUICK_GROUP = {g for m in BENCHES.values() for g in m.GROUPS}


def _run(path, argv, fresh, rows, whole=False):
    write_markdown(path, "machine X", argv, set(fresh), [Row(*r) for r in rows], whole)
    return path.read_text()


def test_partial_rerun_keeps_other_groups_and_lists_each_run(tmp_path):
    out = tmp_path / "b.md"
    _run(
        out,
        ["--full"],
        EVERY_QUICK_GROUP | {"full runs"},
        [
            ("train", "epoch", "4.0 s", ""),
            ("planner", "latency", "140 us", ""),
            ("grid", "eps", "100/s", ""),
            ("full runs", "experiment=paper", "10 min", ""),
        ],
        whole=True,
    )
    text = _run(out, ["--only", "planner", "grid"], {"planner", "grid"}, [("planner", "latency", "70 us", "")])
    assert "| planner | latency | 70 us |" in text and "140 us" not in text
    assert "| grid | eps |" not in text, "a re-run group drops its old rows, even ones it no longer writes"
    assert "| train | epoch | 4.0 s |" in text and "| full runs | experiment=paper | 10 min |" in text
    runs = [line for line in text.splitlines() if line.startswith("- `python -m bench")]
    assert runs == [
        "- `python -m bench --full` at " + runs[0].split(" at ")[1],
        "- `python -m bench --only planner grid` at " + runs[1].split(" at ")[1],
    ]
    assert runs[1].endswith("groups: grid, planner")
    # `make bench` (every group but the full runs) replaces all rows except the full runs' and the
    # runs list keeps only the --full run, for those rows.
    text = _run(out, [], EVERY_QUICK_GROUP, [("train", "epoch", "3.0 s", "")])
    assert "70 us" not in text and "4.0 s" not in text and "| full runs | experiment=paper | 10 min |" in text
    runs = [line for line in text.splitlines() if line.startswith("- `")]
    assert (
        len(runs) == 2
        and runs[0].startswith("- `python -m bench --full`")
        and runs[1].startswith("- `python -m bench`")
    )


def test_a_row_outside_its_bench_groups_is_refused():
    record = Recorder(("grid",))
    record("grid", "eps", "1/s")
    with pytest.raises(ValueError, match="not one of"):
        record("planner", "latency", "1 us")
    assert record.rows == [Row("grid", "eps", "1/s")]


def test_the_suite_cpu_hook_logs_every_python_process_under_the_command(tmp_path):
    """bench.suite_cpu: the command and the process it starts each write one line at exit, with their parent, argv,
    CPU time and the heavy libraries they had loaded."""
    from bench.suite_cpu import read_log, run_logged

    log = tmp_path / "processes.jsonl"
    code = "import subprocess, sys; subprocess.run([sys.executable, '-c', 'import torch'], check=True)"
    proc = run_logged([sys.executable, "-c", code], log)
    assert proc.returncode == 0
    records = {r["pid"]: r for r in read_log(log)}
    assert len(records) == 2 and proc.pid in records
    (child,) = [r for pid, r in records.items() if pid != proc.pid]
    assert child["ppid"] == proc.pid and child["argv"] == ["-c"] and child["started_as"] == "-c"
    assert child["loaded"] == ["torch"] and records[proc.pid]["loaded"] == []
    assert child["cpu_s"] > 0.1 and child["wall_s"] >= child["cpu_s"] / 4  # torch's import is real work


def test_suite_cpu_charges_each_started_process_its_kinds_import_cost():
    from bench.suite_cpu import summarise

    def rec(pid, ppid, argv0, cpu, loaded=(), test="t", started_as=None):
        return {"pid": pid, "ppid": ppid, "argv": [argv0], "started_as": started_as or argv0, "cpu_s": cpu,
                "loaded": list(loaded), "test": test}  # fmt: skip

    records = [
        rec(1, 0, "/x/pytest/__main__.py", 2.0, test=""),
        rec(2, 1, "-c", 100.0, ("torch", "mlflow"), test=""),  # a test worker
        rec(3, 2, "/r/train.py", 20.0, ("lightning", "mlflow", "torch")),
        rec(4, 2, "/r/train.py", 1.0),  # refused before the imports
        rec(5, 2, "/r/evaluate.py", 3.0, ("mlflow", "torch")),  # less CPU than the import cost: charged its own
        rec(6, 3, "-c", 4.0, ("torch",)),
        # a spawned worker takes its parent's argv; it ran in another test's fixture
        rec(7, 5, "/r/evaluate.py", 2.0, started_as="-c", test="tests/a.py::t[1] (setup)"),
    ]
    costs = {"train.py": 10.0, "evaluate.py": 6.0}
    s = summarise(records, pytest_pid=1, costs=costs)
    assert s["workers_cpu_s"] == 100.0 and s["started"] == 5 and s["started_cpu_s"] == 30.0
    assert s["imports_s"] == 13.0
    assert s["kinds"]["train.py"] == {"count": 2, "cpu_s": 21.0, "with_libraries": 1, "imports_s": 10.0}
    assert s["kinds"]["evaluate.py"] == {"count": 1, "cpu_s": 3.0, "with_libraries": 1, "imports_s": 3.0}
    assert s["tests"] == {
        "t": {"count": 4, "cpu_s": 28.0, "imports_s": 13.0},
        "tests/a.py::t[1]": {"count": 1, "cpu_s": 2.0, "imports_s": 0},
    }
    in_one_process = summarise([r for r in records if r["pid"] != 2], pytest_pid=1, costs=costs)
    assert in_one_process["workers_cpu_s"] == 2.0, "without workers, pytest's own process ran the tests"
    assert s["kinds"]["-c (multiprocessing children and others)"] == {
        "count": 2,
        "cpu_s": 6.0,
        "with_libraries": 0,
        "imports_s": 0,
    }


def test_the_suite_cpu_plugin_times_each_test_and_the_summary_shows_what_was_left_waiting(tmp_path):
    """bench.suite_cpu's pytest plugin writes one line per test with its wall time and its worker's CPU; `waiting`
    subtracts the worker's and the started processes' CPU from the wall time."""
    from bench.suite_cpu import read_log, run_logged, tests_log, waiting

    (tmp_path / "test_x.py").write_text(
        "import time\n\ndef test_sleeps():\n    time.sleep(0.5)\n\n"
        "def test_spins():\n    t = time.process_time()\n    while time.process_time() - t < 0.3:\n        pass\n"
    )
    log = tmp_path / "processes.jsonl"
    proc = run_logged([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "test_x.py"], log, cwd=tmp_path)
    assert proc.returncode == 0
    lines = {r["test"]: r for r in read_log(tests_log(log))}
    assert set(lines) == {"test_x.py::test_sleeps", "test_x.py::test_spins"}
    assert lines["test_x.py::test_sleeps"]["wall_s"] >= 0.5 > lines["test_x.py::test_sleeps"]["worker_cpu_s"] + 0.3
    assert lines["test_x.py::test_spins"]["worker_cpu_s"] >= 0.3

    summary = {"tests": {"a": {"cpu_s": 2.0}}}
    rows = waiting([{"test": "b", "wall_s": 1.0, "worker_cpu_s": 1.0}, {"test": "a", "wall_s": 5.0, "worker_cpu_s": 1.0}],
                   summary)  # fmt: skip
    assert [(r["test"], r["processes_cpu_s"], r["left_s"]) for r in rows] == [("a", 2.0, 2.0), ("b", 0.0, 0.0)]


def test_suite_cpu_tells_each_workers_busy_time_and_last_end():
    from bench.suite_cpu import per_worker

    records = [
        {"test": "a", "worker": "gw0", "end": 110.0, "wall_s": 10.0},
        {"test": "b", "worker": "gw0", "end": 130.0, "wall_s": 20.0},
        {"test": "c", "worker": "gw1", "end": 105.0, "wall_s": 5.0},
    ]
    assert per_worker(records, started_at=100.0) == {
        "gw0": {"tests": 2, "busy_s": 30.0, "last_end_s": 30.0},
        "gw1": {"tests": 1, "busy_s": 5.0, "last_end_s": 5.0},
    }
