"""bench's table writer: a partial re-run replaces only its own groups and records every run."""

from __future__ import annotations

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
