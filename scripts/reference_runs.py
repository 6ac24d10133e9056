"""Train and evaluate every run the README and docs/results.md name: ``make reference-runs``.

Each step is one ``train.py``, ``train_perception.py`` or ``evaluate.py`` command whose MLflow run gets the step's name
(``logger.run_name``); ``python figures.py --all`` finds the runs by those names and writes docs/results.md and the
figures from them. A step whose run is already FINISHED in the store is skipped, so the same command after an
interruption goes on where it stopped (a killed training run goes on with ``resume=true``). An evaluation takes its
checkpoint from the named training run (``runs:/<its name>``).

    python scripts/reference_runs.py                  # everything, into mlruns/ (hours: docs/results.md says how long)
    python scripts/reference_runs.py --only paper     # the steps whose names start with "paper"
    python scripts/reference_runs.py --list           # the steps and their commands
"""

from __future__ import annotations

import argparse
import itertools
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

SEEDS = (0, 1, 2)
GRID_10K = ["eval.batched=true", "eval.episodes=10000", "eval.baselines=[expert]"]
PEOPLE = ["eval.disturb_p=0.1", "eval.failures.disturb_goal_p=0.05"]
# The conditions `robust` is scored on (README, "Results"): the paper's failure model, and the held-out profiles.
ROBUST_CONDITIONS = {
    "paper-0.2": ["eval/failures=paper", "eval.failure_p=0.2"],
    "paper-0.5": ["eval/failures=paper", "eval.failure_p=0.5"],
    "wide-0.2": ["eval/failures=wide", "eval.failure_p=0.2"],
    "wide-0.5": ["eval/failures=wide", "eval.failure_p=0.5"],
    "wide-people-0.2": ["eval/failures=wide", "eval.failure_p=0.2", *PEOPLE],
    "adversarial-0.2": ["eval/failures=adversarial", "eval.failure_p=0.2"],
}
# A permute task's cycle types held out of `permute-cycles23` (trained on transpositions and 3-cycles), at 5 cubes.
HELD_OUT_CYCLES = {"4": "[[4]]", "5": "[[5]]", "2+2": "[[2,2]]", "2+3": "[[2,3]]"}
# The arm renders offscreen (its camera observer, its videos): EGL unless the caller chose another backend.
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
ROBOTS = ("Panda", "Baxter", "UR5e", "Kinova3", "Sawyer")
ARM = ["env=robosuite", "eval.workers=2"]
ENCODER = "board-encoder-seed0"  # the learned detector's encoder (train_perception.py)
ENCODER_N5 = "board-encoder-n5-seed0"  # the same, for scenes of up to five cubes
# The experiments the steps' runs go to: train.py's and evaluate.py's, and train_perception.py's.
EXPERIMENTS = ("swap-cubes", "swap-cubes-perception")


@dataclass(frozen=True)
class Step:
    name: str
    script: str  # train.py, train_perception.py or evaluate.py
    args: tuple[str, ...]
    checkpoint: str | None = None  # an evaluation's training run, by name
    needs: tuple[str, ...] = ()  # other runs its arguments name (the learned detector's encoder)
    # One thread (the paper's recipe): it runs beside the next such step, one per core of the 2-core machine.
    pairs: bool = False

    def command(self) -> list[str]:
        """The step's command line (an evaluation names its checkpoint's run, ``runs:/<name>``)."""
        args = [*self.args, f"logger.run_name={self.name}"]
        if self.checkpoint is not None:
            args.insert(0, f"checkpoint=runs:/{self.checkpoint}")
        return [sys.executable, self.script, *args]


def steps() -> list[Step]:
    out = []
    for s in SEEDS:  # the paper's recipe
        out.append(Step(f"paper-seed{s}", "train.py", ("experiment=paper", f"seed={s}"), pairs=True))
    for s in SEEDS:
        out.append(Step(f"paper-seed{s}@grid-0.2", "evaluate.py", tuple(GRID_10K), f"paper-seed{s}"))
    out.append(Step("fast-seed0", "train.py", ("experiment=fast",)))
    out.append(Step("fast-seed0@grid-0.2", "evaluate.py", tuple(GRID_10K), "fast-seed0"))
    for s in SEEDS:
        out.append(Step(f"robust-seed{s}", "train.py", ("experiment=robust", f"seed={s}")))
        for cond, args in ROBUST_CONDITIONS.items():
            out.append(Step(f"robust-seed{s}@{cond}", "evaluate.py", (*GRID_10K, *args), f"robust-seed{s}"))
    for s in SEEDS:
        out.append(Step(f"permute-seed{s}", "train.py", ("experiment=permute", f"seed={s}")))
        for n in (2, 3, 4, 5, 6):
            task = ("task=permute", f"task.n_cubes={n}")
            out.append(Step(f"permute-seed{s}@n{n}", "evaluate.py", (*GRID_10K, *task), f"permute-seed{s}"))
        wide = ("task=permute", "task.n_cubes=4", "eval/failures=wide", *PEOPLE)
        out.append(Step(f"permute-seed{s}@n4-wide-people", "evaluate.py", (*GRID_10K, *wide), f"permute-seed{s}"))
    sweep = (
        "task=permute",
        "task.n_cubes=4",
        "eval.sweep.failure_p=[0.0,0.1,0.2,0.3,0.4,0.5]",
        "eval.sweep.episodes=10000",
    )
    out.append(Step("permute-seed0@n4-sweep", "evaluate.py", (*GRID_10K, *sweep), "permute-seed0"))
    for n in (2, 3, 4, 5, 6):  # FF-Replan and the open-loop plan, one episode at a time, beside the set network
        args = ("task=permute", f"task.n_cubes={n}", "eval.episodes=500", "eval.baselines=[pddl,open_loop]",
                "eval.workers=2")  # fmt: skip
        out.append(Step(f"permute-seed0@n{n}-planners", "evaluate.py", args, "permute-seed0"))
    slots = ("experiment=permute", "encoding=slots", "model=lstm3")
    out.append(Step("permute-slots-seed0", "train.py", slots))
    for n in (2, 3, 4):
        task = ("task=permute", f"task.n_cubes={n}")
        out.append(Step(f"permute-slots-seed0@n{n}", "evaluate.py", (*GRID_10K, *task), "permute-slots-seed0"))
    cycles = ("experiment=permute", "task.n_cubes=[2,3,4,5]", "task.goals=[[2],[3]]")
    # The recipe; without its End gate; without it, each cube token also saying whether the cube is home and
    # whether its goal is taken.
    for name, extra in (
        ("permute-cycles23-seed0", ()),
        ("permute-nogate-cycles23-seed0", ("model.net.end_gate=false",)),
        ("permute-goalbits-cycles23-seed0", ("model.net.end_gate=false", "encoding.goal_bits=true")),
    ):
        out.append(Step(name, "train.py", (*cycles, *extra)))
        for label, goals in HELD_OUT_CYCLES.items():
            task = ("task=permute", "task.n_cubes=5", f"task.goals={goals}")
            out.append(Step(f"{name}@{label}", "evaluate.py", (*GRID_10K, *task), name))
    for robot in ROBOTS:  # the swap on every arm, the robust checkpoint
        args = (*ARM, f"env.robot={robot}", "eval.episodes=20", "eval.baselines=[expert]", "env.video.episodes=1")
        out.append(Step(f"robust-seed0@arm-{robot}", "evaluate.py", args, "robust-seed0"))
    for robot in ("Panda", "Baxter"):
        args = (*ARM, f"env.robot={robot}", "env.observer=camera", "eval.episodes=20", "eval.baselines=[expert]")
        out.append(Step(f"robust-seed0@arm-{robot}-camera", "evaluate.py", args, "robust-seed0"))
    out.append(Step(ENCODER, "train_perception.py", ()))
    # The camera's closed loop: both detectors through the board's markers, nominal and randomised, 50 episodes.
    for robot in ("Panda", "Baxter"):
        for detector, view in itertools.product(("color", "learned"), ("nominal", "randomised")):
            args = (*ARM, f"env.robot={robot}", "env.observer=camera", f"env/perception={detector}",
                    "env.perception.board=markers", f"env/view={view}", "eval.episodes=50", "eval.baselines=[expert]")  # fmt: skip
            needs = ()
            if detector == "learned":
                args, needs = (*args, f"env.perception.checkpoint=runs:/{ENCODER}"), (ENCODER,)
            name = f"robust-seed0@camera-{robot}-{detector}-{view}"
            out.append(Step(name, "evaluate.py", args, "robust-seed0", needs=needs))
    for robot, observer in (("Panda", "state"), ("Baxter", "state"), ("Panda", "camera")):
        args = (*ARM, "task=permute", "task.n_cubes=3", f"env.robot={robot}", f"env.observer={observer}",
                "eval.episodes=50", "eval.baselines=[expert]")  # fmt: skip
        out.append(Step(f"permute-seed0@arm-{robot}-{observer}-n3", "evaluate.py", args, "permute-seed0"))
    out.append(Step(ENCODER_N5, "train_perception.py", ("data.source.cubes=5",)))
    args = (*ARM, "task=permute", "task.n_cubes=3", "env.robot=Panda", "env.observer=camera", "env/perception=learned",
            "eval.episodes=50", "eval.baselines=[expert]", f"env.perception.checkpoint=runs:/{ENCODER_N5}")  # fmt: skip
    out.append(Step("permute-seed0@arm-Panda-camera-learned-n3", "evaluate.py", args, "permute-seed0", (ENCODER_N5,)))
    return out


def _experiments(client) -> list[str]:
    """The ids of the `EXPERIMENTS` the store has."""
    return [e.experiment_id for e in map(client.get_experiment_by_name, EXPERIMENTS) if e is not None]


def finished_runs(tracking_uri: str) -> dict[str, str]:
    """The newest FINISHED run id of every run name in the store's `EXPERIMENTS`."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri)
    experiments = _experiments(client)
    if not experiments:
        return {}
    found = {}
    for run in client.search_runs(
        experiments, "attributes.status = 'FINISHED'", order_by=["attributes.start_time DESC"], max_results=5000
    ):
        found.setdefault(run.data.tags.get("mlflow.runName"), run.info.run_id)
    return found


def main(argv=None) -> int:
    from src.tracking.store import DEFAULT_TRACKING_URI

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", nargs="*", help="run only the steps whose names start with one of these")
    p.add_argument("--list", action="store_true", help="print the steps and their commands, run nothing")
    args = p.parse_args(argv)
    todo = [s for s in steps() if not args.only or s.name.startswith(tuple(args.only))]
    if args.list:
        for s in todo:
            print(
                f"{s.name}: python {s.script} {' '.join(s.args)}"
                + (f" (checkpoint: {s.checkpoint})" if s.checkpoint else "")
            )
        return 0
    t_all = time.monotonic()
    while todo:
        done = finished_runs(DEFAULT_TRACKING_URI)
        batch = [todo.pop(0)]
        if batch[0].pairs and todo and todo[0].pairs:
            batch.append(todo.pop(0))
        procs = []
        for step in batch:
            if step.name in done:
                print(f"{step.name}: done ({done[step.name][:8]})", flush=True)
                continue
            missing = [n for n in (step.checkpoint, *step.needs) if n is not None and n not in done]
            if missing:
                print(f"error: {step.name} needs the FINISHED training run {missing[0]}", file=sys.stderr)
                return 1
            cmd = step.command()
            if step.script != "evaluate.py" and _interrupted(step.name):
                cmd.append("resume=true")
            print(f"{step.name}: {' '.join(cmd[1:])}", flush=True)
            procs.append((step, time.monotonic(), subprocess.Popen(cmd, cwd=REPO, env=ENV)))
        for step, t0, proc in procs:
            code = proc.wait()
            print(f"{step.name}: exit {code} after {time.monotonic() - t0:.0f} s", flush=True)
            if code != 0:
                return code
    print(f"all steps done after {(time.monotonic() - t_all) / 60:.1f} min", flush=True)
    return 0


def _interrupted(name: str) -> bool:
    """Whether a training run of this name was started and not finished (resume=true then goes on with it)."""
    from mlflow.tracking import MlflowClient

    from src.tracking.store import DEFAULT_TRACKING_URI

    client = MlflowClient(DEFAULT_TRACKING_URI)
    experiments = _experiments(client)
    if not experiments:
        return False
    runs = client.search_runs(experiments, f"tags.`mlflow.runName` = '{name}'")
    return any(r.info.status in ("RUNNING", "KILLED") for r in runs)


if __name__ == "__main__":
    sys.exit(main())
