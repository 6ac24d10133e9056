"""Benchmarks: print a table and write docs/benchmarks.md with the machine description.

Every figure is a median over repeats; ratios compare runs measured in the same invocation.

    python -m bench                  # everything quick (a few minutes)
    python -m bench --full           # also a full 150-epoch paper run and time-to-accuracy runs (~10 min more)
    python -m bench --only planner generator
    python -m bench --only cubes     # N cubes: the set network's latency, FF-Replan's plans
    python -m bench --only keras     # the paper's stack beside the project (needs `make keras-venv`)
    python -m bench --only recipes   # fast and robust as a user runs them, robust's closed loop (~10 min)

Each group is a module of this package with ``GROUPS`` (the row groups it writes) and ``run(record)``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bench import cubes, full_runs, generator, grid, keras_reference, planner, recipes, robosuite, serving, training
from bench.common import Recorder, machine
from bench.markdown import write_markdown
from src import REPO_ROOT

BENCHES = {
    "training": training,
    "generator": generator,
    "planner": planner,
    "grid": grid,
    "robosuite": robosuite,
    "serving": serving,
    "cubes": cubes,
}
# Run only when asked for with --only: they need something the project's environment does not have.
OPTIONAL = {"keras": keras_reference, "recipes": recipes}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", nargs="*", choices=sorted(BENCHES | OPTIONAL), help="run only these groups")
    p.add_argument("--full", action="store_true", help="also run full paper/fast trainings (about 10 min)")
    p.add_argument("--out", default=str(REPO_ROOT / "docs" / "benchmarks.md"))
    args = p.parse_args(argv)
    desc = machine()
    print(desc)
    modules = [(BENCHES | OPTIONAL)[name] for name in args.only or BENCHES] + ([full_runs] if args.full else [])
    rows, fresh = [], set()
    for module in modules:
        record = Recorder(module.GROUPS)
        module.run(record)
        rows += record.rows
        fresh |= set(module.GROUPS)
    whole = fresh == {g for m in (*BENCHES.values(), full_runs) for g in m.GROUPS}
    write_markdown(Path(args.out), desc, argv, fresh, rows, whole)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
