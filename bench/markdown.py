"""docs/benchmarks.md: the rows of this invocation merged with the groups an earlier one measured."""

from __future__ import annotations

import time
from pathlib import Path

from bench.common import Row

HEADER = "| group | measure | value | note |"


def write_markdown(path: Path, desc: str, argv: list[str], fresh: set[str], rows: list[Row], whole: bool) -> None:
    """Write the table of ``rows``, measured for the row groups ``fresh``. Unless the run measured every
    group (``whole``), rows of the groups not re-run are kept from the existing file, and the list of runs
    says which invocation measured which groups."""
    now = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    runs, kept = [], []
    if path.exists() and not whole:
        text = path.read_text().splitlines()
        runs = [line for line in text if line.startswith("- `python -m bench")]
        in_table = False
        for line in text:
            if line == HEADER:
                in_table = True
            elif in_table and line.startswith("| ") and line.split(" | ")[0][2:] not in fresh:
                kept.append(line)
        # Drop earlier runs whose every group has been measured again.
        runs = [r for r in runs if not set(r.split("groups: ")[-1].split(", ")) <= fresh]
    command = " ".join(["python -m bench", *argv])
    runs.append(f"- `{command}` at {now}; {desc}; groups: {', '.join(sorted(fresh))}")
    lines = [
        "# Benchmarks",
        "",
        "Written by `make bench` (`python -m bench [--full] [--only ...]`). Each run lists the",
        "groups it measured; a group's rows come from the last run that lists it.",
        "",
        *runs,
        "",
        "Values are medians over repeats; ratios compare runs of one invocation. This shared 2-core VM",
        "drifts: the same code measured up to ~1.9x slower in one session's later hours, so compare",
        "within a run, not across runs.",
        "",
        HEADER,
        "|---|---|---|---|",
    ]
    lines += kept + [f"| {r.group} | {r.measure} | {r.value} | {r.note} |" for r in rows]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
