"""evaluate.py end to end on the grid world: summaries, baselines, MLflow linkage, sweeps."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from omegaconf import open_dict

from src.config.errors import ConfigError
from src.evaluation.run import run_evaluation
from tests.helpers import REPO, compose_eval, compose_train, one_line_error

# Every test here runs evaluate.py or trains a checkpoint: the quick loop (make test-fast) leaves them out.
pytestmark = pytest.mark.slow


@pytest.mark.usefixtures("seeded_store")
def test_evaluation_reports_baselines_and_links_the_training_run(tiny_checkpoint, tmp_path):
    cfg = compose_eval(
        [
            f"checkpoint={tiny_checkpoint}",
            "eval.episodes=10",
            "eval.sweep.failure_p=[0.0,0.5]",
            "eval.sweep.episodes=6",
            "logger.experiment_name=ev",
        ],
        tmp_path,
    )
    results = run_evaluation(cfg)
    assert set(results) >= {"lstm", "expert", "pddl", "sweeps"}
    assert results["expert"]["success_rate"] == 1.0, "the oracle solves every episode"
    assert results["pddl"]["success_rate"] == 1.0
    lstm = results["lstm"]
    assert lstm["success_ci_low"] <= lstm["success_rate"] <= lstm["success_ci_high"]
    # Same seeded episodes: the expert meets failures in every condition with failure_p > 0.
    assert results["expert"]["injected_pick_slip"] > 0
    assert results["expert"]["recovered_pick_slip"] == results["expert"]["injected_pick_slip"]
    out = Path(cfg.paths.output_dir)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["expert"]["episodes"] == 10
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 30  # 10 episodes x 3 policies, written as they finish
    assert (out / "sweep_failure_p.png").exists()
    client = MlflowClient(cfg.logger.tracking_uri)
    run = client.get_run(results["mlflow_run_id"])
    assert run.data.tags["run_type"] == "eval" and run.info.status == "FINISHED"
    assert run.data.metrics["expert/success_rate"] == 1.0
    arts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"summary.json", "summary.md", "episodes.jsonl", "sweep_failure_p.png"} <= arts


def test_batched_evaluation_steps_network_and_expert_as_one_batch(tiny_checkpoint, tmp_path):
    cfg = compose_eval(
        [
            f"checkpoint={tiny_checkpoint}",
            # Few episodes: the PDDL replanner's run one at a time, a Fast Downward run per plan (~0.2 s each).
            "eval.episodes=12",
            "eval.batched=true",
            "eval.sweep.failure_p=[0.0,0.5]",
            "eval.sweep.episodes=8",
            "~logger",
        ],
        tmp_path,
    )
    results = run_evaluation(cfg)
    for name in ("lstm", "expert"):
        assert results[name]["episodes"] == 12 and "episodes_per_s" in results[name]
    assert results["expert"]["success_rate"] == 1.0
    assert results["expert"]["recovered_misplace"] == results["expert"]["injected_misplace"] > 0
    assert "episodes_per_s" not in results["pddl"] and results["pddl"]["success_rate"] == 1.0
    sweep = results["sweeps"]["failure_p"]["expert"]
    assert [r["failure_p"] for r in sweep] == [0.0, 0.5] and all(r["success_rate"] == 1.0 for r in sweep)
    # Only the one-by-one PDDL episodes have per-episode rows.
    lines = (Path(cfg.paths.output_dir) / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 12 and all(json.loads(x)["policy"] == "pddl" for x in lines)


def test_a_narrow_checkpoint_is_scored_on_the_held_out_failure_profiles(tiny_checkpoint, tmp_path):
    """A checkpoint trained on the paper's failure model, scored on ``wide`` and ``adversarial``: the failures its
    data never had happen (drops on the way, misplaces two cells away), the expert and the PDDL replanner recover
    from every one, and the summary names the profile and what it resolved to."""
    seen = {}
    for profile, batched in (("train", False), ("wide", False), ("wide", True), ("adversarial", True)):
        cfg = compose_eval(
            [
                f"checkpoint={tiny_checkpoint}",
                f"eval/failures={profile}",
                f"eval.batched={str(batched).lower()}",
                # The PDDL replanner once, one episode at a time, on fewer episodes (a Fast Downward run per plan).
                "eval.episodes=" + ("10" if (profile, batched) == ("wide", False) else "200"),
                "eval.failure_p=0.5",
                "eval.baselines=" + ("[expert,pddl]" if (profile, batched) == ("wide", False) else "[expert]"),
                "~logger",
            ],
            tmp_path / f"{profile}-{batched}",
        )
        results = run_evaluation(cfg)
        seen[profile, batched] = results
        assert results["condition"]["failures"]["profile"] == profile
        for name in {"expert", "pddl"} & set(results):
            r = results[name]
            if profile == "adversarial":  # a finishing place failing half the time can outlast 100 steps
                assert r["premature_end_rate"] == 0.0 and r["success_rate"] > 0.9, name
                continue
            assert r["success_rate"] == 1.0, (profile, name)
            for kind in ("pick_slip", "misplace", "carry_drop"):
                assert r[f"recovered_{kind}"] == r[f"injected_{kind}"], (profile, name, kind)
            if profile == "wide":  # each of its failures met, by each policy
                assert min(r[f"injected_{kind}"] for kind in ("pick_slip", "misplace", "carry_drop")) > 0, name
    # The tiny checkpoint's data came from the paper's model: "train" adds nothing to the rates.
    assert seen["train", False]["condition"]["failures"] == {
        "profile": "train",
        "pick_fail_p": 0.5,
        "place_fail_p": 0.5,
        "disturb_p": 0.0,
    }
    assert seen["train", False]["expert"]["injected_carry_drop"] == 0
    wide = seen["wide", False]["condition"]["failures"]
    assert (wide["misplace_radius"], wide["misplace_onto_special"], wide["carry_drop_p"]) == (2, True, 0.05)
    for key in (("wide", False), ("wide", True), ("adversarial", True)):
        assert seen[key]["expert"]["injected_carry_drop"] > 0, key
    adversarial = seen["adversarial", True]["condition"]["failures"]
    assert adversarial["misplace_same_cell"] and adversarial["finish_fail_p"] == 0.5
    # Where the cubes went, per episode: misplaces two cells away happen only in the wide profiles.
    rows = [json.loads(x) for x in (tmp_path / "wide-False" / "out" / "episodes.jsonl").read_text().splitlines()]
    assert {r["policy"] for r in rows} == {"lstm", "expert", "pddl"}
    assert sum(r["injected"]["carry_drop"] for r in rows if r["policy"] == "expert") > 0


def test_the_batched_network_runs_on_the_device_asked_for(tiny_checkpoint, tmp_path):
    """eval.device: auto gives the numbers of the device it stands for (the CPU without a GPU; on a GPU machine it
    puts the batched network there, whose rounding is the GPU's); cuda where torch sees none is one line before
    anything runs."""
    import torch

    from src.evaluation.run import eval_device

    resolved = eval_device("auto")
    assert resolved == ("cuda" if torch.cuda.is_available() else "cpu")
    runs = {}
    for device in ("auto", resolved):
        cfg = compose_eval(
            [
                f"checkpoint={tiny_checkpoint}",
                "eval.batched=true",
                "eval.episodes=200",
                f"eval.device={device}",
                "eval.baselines=[]",
                "~logger",
            ],
            tmp_path / device,
        )
        runs[device] = run_evaluation(cfg)["lstm"]
    assert runs["auto"]["episodes"] == 200
    assert runs["auto"]["success_rate"] == runs[resolved]["success_rate"]
    assert runs["auto"]["failure_contexts"] == runs[resolved]["failure_contexts"]
    if not torch.cuda.is_available():
        cfg = compose_eval([f"checkpoint={tiny_checkpoint}", "eval.device=cuda", "~logger"], tmp_path / "cuda")
        with pytest.raises(ConfigError, match=r"eval\.device=cuda is not allowed here: torch sees no CUDA device"):
            run_evaluation(cfg)
        assert not (tmp_path / "cuda" / "out").exists()


def test_eval_links_to_the_training_run_id(tmp_path, tiny_overrides, seed_store):
    from src.training.run import run_training

    # Trained on a widened failure model: eval/failures=train (the default) evaluates with it.
    wide = ["data.misplace_radius=2", "data.carry_drop_p=0.1"]
    seed_store(tmp_path / "train" / "mlruns")
    metrics = run_training(
        compose_train([*tiny_overrides, *wide, "test=false", "logger.run_name=tiny-seed0"], tmp_path / "train")
    )
    ckpt = tmp_path / "train" / "out" / "checkpoints" / "best.ckpt"
    cfg = compose_eval([f"checkpoint={ckpt}", "eval.episodes=5", "eval.baselines=[]"], tmp_path / "ev")
    with open_dict(cfg):
        cfg.logger.tracking_uri = f"sqlite:///{tmp_path}/train/mlruns/mlflow.db"
    results = run_evaluation(cfg)
    failures = results["condition"]["failures"]
    assert (failures["profile"], failures["misplace_radius"], failures["carry_drop_p"]) == ("train", 2, 0.1)
    run = MlflowClient(cfg.logger.tracking_uri).get_run(results["mlflow_run_id"])
    assert run.data.tags["training_run_id"] == metrics["run_id"]
    # runs:/<id> fetches the same checkpoint from the store.
    with open_dict(cfg):
        cfg.checkpoint = f"runs:/{metrics['run_id']}"
    again = run_evaluation(cfg)
    assert again["lstm"]["success_rate"] == results["lstm"]["success_rate"]
    # runs:/<run name>: the newest finished training run of that name (the evaluation runs are not candidates).
    with open_dict(cfg):
        cfg.checkpoint, cfg.logger.run_name = "runs:/tiny-seed0", "tiny-seed0"
    named = run_evaluation(cfg)
    assert named["lstm"]["success_rate"] == results["lstm"]["success_rate"]
    assert (
        MlflowClient(cfg.logger.tracking_uri).get_run(named["mlflow_run_id"]).data.tags["mlflow.runName"]
        == "tiny-seed0"
    )
    with open_dict(cfg):
        cfg.checkpoint = "runs:/tiny-seed1"
    with pytest.raises(ConfigError, match="no FINISHED training run named 'tiny-seed1'"):
        run_evaluation(cfg)
    with open_dict(cfg):
        cfg.checkpoint = f"runs:/{metrics['run_id']}"
    # A deleted training run is refused, not evaluated and linked to.
    MlflowClient(cfg.logger.tracking_uri).delete_run(metrics["run_id"])
    with pytest.raises(ConfigError, match="that run is deleted"):
        run_evaluation(cfg)


@pytest.mark.parametrize(
    "override,key",
    [
        ("checkpoint=/nonexistent.ckpt", "checkpoint"),
        ("eval.failure_p=1.2", "eval.failure_p"),
        ("eval.episodes=0", "eval.episodes"),
        ("env=nope", "env"),
        ("eval.baselines=[oracle]", "eval.baselines"),
        ("eval.batched=sometimes", "eval.batched"),
        ("eval.failures.misplace_radius=0", "eval.failures.misplace_radius"),
        ("eval/failures=nastiest", "eval/failures"),
        ("eval.device=tpu", "eval.device"),
    ],
)
def test_bad_eval_input_fails_with_one_line(override, key, tmp_path):
    args = [
        sys.executable,
        "evaluate.py",
        override,
        f"paths.mlruns_dir={tmp_path}/mlruns",
        f"hydra.run.dir={tmp_path}/o",
    ]
    if not override.startswith("checkpoint"):
        args.append("checkpoint=/nonexistent.ckpt")
    proc = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert key in one_line_error(proc)
    assert not (tmp_path / "mlruns").exists()


# (override, what the line names, through the command line or in-process: what evaluate.py runs, which raises the
# ConfigError it prints as that line)
BAD_INPUTS_WITH_A_CHECKPOINT = [
    ("env.robot=NoSuchRobot", "env.robot", "evaluate.py"),
    ("env.cell_size=-1", "env.cell_size", "run_evaluation"),
    ("env.grid_origin=[2.0,2.0]", "off the table", "run_evaluation"),
    ("eval.seed=-1", "eval.seed", "evaluate.py"),
    ("eval.sweep.failure_p=0.1", "eval.sweep.failure_p", "run_evaluation"),
    ("eval.baselines=expert", "eval.baselines", "run_evaluation"),
    ("eval.sweep.episodes=0 eval.sweep.failure_p=[0.1]", "eval.sweep.episodes", "run_evaluation"),
    ("env.video.episodes=[-1]", "env.video.episodes", "run_evaluation"),
]


@pytest.mark.parametrize("override,key,through", BAD_INPUTS_WITH_A_CHECKPOINT)
def test_bad_eval_input_with_a_real_checkpoint_is_one_line(override, key, through, tiny_checkpoint, tmp_path):
    """Values checked only once the checkpoint is loaded or the scene is built (the arm's keys) are one line too,
    with nothing logged; a scalar where a list belongs is not read letter by letter."""
    overrides = [f"checkpoint={tiny_checkpoint}", *override.split()]
    if override.startswith("env."):
        overrides.insert(0, "env=robosuite")
    if through == "evaluate.py":
        args = [
            sys.executable,
            "evaluate.py",
            *overrides,
            f"paths.mlruns_dir={tmp_path}/mlruns",
            f"hydra.run.dir={tmp_path}/o",
        ]
        proc = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2, proc.stderr[-2000:]
        assert not [x for x in proc.stderr.splitlines() if x.startswith("Traceback")]
        message = [x for x in proc.stderr.splitlines() if x.strip() and "robosuite" not in x.lower()[:40]][-1]
        assert message.startswith("error: "), proc.stderr[-2000:]
    else:
        with pytest.raises(ConfigError) as refused:
            run_evaluation(compose_eval(overrides, tmp_path))
        message = str(refused.value)
        assert "\n" not in message
    assert key in message and "'e', 'x'" not in message, message
    assert not (tmp_path / "mlruns").exists()


@pytest.mark.parametrize("content", ["text", "dir"])
def test_a_checkpoint_that_is_text_or_a_directory_fails_with_one_line(content, tmp_path):
    path = tmp_path / "x.ckpt"
    if content == "text":
        path.write_text("hello, not a checkpoint\n")
    else:
        path.mkdir()
    args = [
        sys.executable,
        "evaluate.py",
        f"checkpoint={path}",
        f"paths.mlruns_dir={tmp_path}/m",
        f"hydra.run.dir={tmp_path}/o",
    ]
    proc = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert one_line_error(proc).startswith("error: checkpoint=")


def test_a_sweep_of_a_perfect_policy_keeps_its_results(tiny_checkpoint, tmp_path, monkeypatch, seed_store):
    """A success rate of 1.0 does not break the sweep plot, and a plot that fails loses no numbers."""
    from src.evaluation import report
    from src.evaluation.summary import wilson_interval

    assert wilson_interval(300, 300)[1] == 1.0 and wilson_interval(0, 300)[0] == 0.0
    overrides = [
        f"checkpoint={tiny_checkpoint}",
        "eval.episodes=20",
        "eval.baselines=[expert]",
        "eval.sweep.failure_p=[0.0,0.3]",
        "eval.sweep.episodes=100",
        "eval.max_steps=30",
    ]
    for name in ("a", "b"):
        seed_store(tmp_path / name / "mlruns")
    results = run_evaluation(compose_eval(overrides, tmp_path / "a"))
    assert results["sweeps"]["failure_p"]["expert"][0]["success_rate"] == 1.0
    assert (tmp_path / "a" / "out" / "sweep_failure_p.png").exists()

    def broken_plot(*args, **kwargs):
        raise RuntimeError("a figure failed")

    monkeypatch.setattr(report, "plot_sweep", broken_plot)
    cfg = compose_eval(overrides, tmp_path / "b")
    with pytest.raises(RuntimeError, match="a figure failed"):
        run_evaluation(cfg)
    assert json.loads((tmp_path / "b" / "out" / "summary.json").read_text())["expert"]["success_rate"] == 1.0
    assert (tmp_path / "b" / "out" / "summary.md").exists()
    client = MlflowClient(cfg.logger.tracking_uri)
    (run,) = client.search_runs([client.get_experiment_by_name(cfg.logger.experiment_name).experiment_id])
    assert run.data.metrics["expert/success_rate"] == 1.0
    assert "summary.json" in {a.path for a in client.list_artifacts(run.info.run_id)}


TIMING_KEYS = ("wall_s", "latency_ns_median", "primitive_wall_s")


def _evaluate_args(out: Path, mlruns: Path, *overrides: str) -> list[str]:
    return [sys.executable, "evaluate.py", *overrides, f"hydra.run.dir={out}", f"paths.mlruns_dir={mlruns}"]


def _untimed_rows(path: Path) -> list[dict]:
    return [{k: v for k, v in json.loads(x).items() if k not in TIMING_KEYS} for x in path.read_text().splitlines()]


def test_a_killed_episode_worker_is_replaced_and_the_episodes_do_not_change(tiny_checkpoint, tmp_path, seed_store):
    """kill -9 of one of evaluate.py's episode workers: a new pool runs the episodes not yet returned, with the
    same seeds, so the run ends as one without the kill (exit 0, the same episodes.jsonl and summary)."""
    import time

    import psutil

    common = [f"checkpoint={tiny_checkpoint}", "eval.episodes=1000", "eval.baselines=[expert]", "eval.max_steps=30"]
    for mlruns in (tmp_path / "mlruns", tmp_path / "ref" / "mlruns"):
        seed_store(mlruns)
    proc = subprocess.Popen(
        _evaluate_args(tmp_path / "killed", tmp_path / "mlruns", *common, "eval.workers=2"),
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    jsonl = tmp_path / "killed" / "episodes.jsonl"
    deadline = time.time() + 240
    while not (jsonl.exists() and len(jsonl.read_text().splitlines()) >= 100):
        assert proc.poll() is None and time.time() < deadline, "evaluate.py ended before a worker could be killed"
        time.sleep(0.02)
    workers = [c for c in psutil.Process(proc.pid).children() if "spawn_main" in " ".join(c.cmdline())]
    assert len(workers) == 2, workers
    workers[0].kill()
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out[-3000:]
    assert "an episode worker died" in out, out[-3000:]

    reference = run_evaluation(compose_eval([*common, "eval.workers=1"], tmp_path / "ref"))
    assert _untimed_rows(jsonl) == _untimed_rows(tmp_path / "ref" / "out" / "episodes.jsonl")
    killed = json.loads((tmp_path / "killed" / "summary.json").read_text())
    for policy in ("lstm", "expert"):
        assert killed[policy]["success_rate"] == reference[policy]["success_rate"]
        assert killed[policy]["episodes"] == reference[policy]["episodes"] == 1000


@pytest.mark.usefixtures("seeded_store")
def test_sigterm_mid_sweep_keeps_what_finished_and_marks_the_run_killed(tiny_checkpoint, tmp_path):
    """SIGTERM while the sweep runs: exit 143; the summary holds both policies and the sweep points that finished;
    the MLflow run, which got their metrics as each finished, is KILLED with the summary attached."""
    import signal
    import time

    out = tmp_path / "o"
    proc = subprocess.Popen(
        _evaluate_args(
            out,
            tmp_path / "mlruns",
            f"checkpoint={tiny_checkpoint}",
            "eval.episodes=50",
            "eval.max_steps=30",
            "eval.baselines=[expert]",
            "eval.sweep.failure_p=[0.0,0.2,0.4]",
            "eval.sweep.episodes=500",
        ),  # fmt: skip
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    summary = out / "summary.json"
    deadline = time.time() + 240
    while True:
        assert proc.poll() is None and time.time() < deadline, "evaluate.py ended before the sweep could be stopped"
        try:
            done = json.loads(summary.read_text())
        except (OSError, ValueError):  # not there yet, or caught mid-write
            done = {}
        if done.get("sweeps", {}).get("failure_p", {}).get("lstm"):
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err[-3000:]
    client = MlflowClient(f"sqlite:///{tmp_path}/mlruns/mlflow.db")
    (run,) = client.search_runs([client.get_experiment_by_name("swap-cubes").experiment_id])

    kept = json.loads(summary.read_text())
    assert kept["lstm"]["episodes"] == kept["expert"]["episodes"] == 50
    table = kept["sweeps"]["failure_p"]
    assert len(table["lstm"]) >= 1 and sum(len(rows) for rows in table.values()) < 6, "stopped mid-sweep"
    assert run.info.status == "KILLED"
    assert run.data.metrics["lstm/success_rate"] == kept["lstm"]["success_rate"]
    assert "summary.json" in {a.path for a in client.list_artifacts(run.info.run_id)}
    # An interrupted run gets its artifacts and status only, so these metrics were logged as each point finished.
    history = client.get_metric_history(run.info.run_id, "lstm/sweep_failure_p/success_rate")
    assert [m.value for m in sorted(history, key=lambda m: m.step)] == [r["success_rate"] for r in table["lstm"]]

    # eval.resume=true keeps the finished policies and sweep points and runs the rest, into the same run.
    resumed = subprocess.run([*proc.args, "eval.resume=true"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    final = json.loads(summary.read_text())
    assert final["lstm"] == kept["lstm"] and final["expert"] == kept["expert"]
    for name, rows in table.items():
        assert final["sweeps"]["failure_p"][name][: len(rows)] == rows
    assert {name: len(rows) for name, rows in final["sweeps"]["failure_p"].items()} == {"lstm": 3, "expert": 3}
    (again,) = client.search_runs([client.get_experiment_by_name("swap-cubes").experiment_id])
    assert again.info.run_id == run.info.run_id and again.info.status == "FINISHED"
    assert len(client.get_metric_history(run.info.run_id, "expert/sweep_failure_p/success_rate")) == 3


def test_an_evaluation_stopped_mid_policy_resumes_to_the_uninterrupted_result(tiny_checkpoint, tmp_path, seed_store):
    """SIGTERM while the LSTM's episodes run, then the same command with eval.resume=true and a new run directory:
    it finds the interrupted evaluation under paths.resume_search_dirs, goes on from the episodes in its
    episodes.jsonl, in the same MLflow run, and ends with the episodes and summary of a run never stopped. A resume
    into a directory of another evaluation or of a finished one, or with no unfinished one to find, is refused with
    one line."""
    import signal
    import time

    common = [f"checkpoint={tiny_checkpoint}", "eval.episodes=1000", "eval.baselines=[expert]", "eval.max_steps=30"]
    for attempt in range(3):
        base = tmp_path / f"try{attempt}"
        out, mlruns = base / "o", base / "mlruns"
        seed_store(mlruns)
        proc = subprocess.Popen(
            _evaluate_args(out, mlruns, *common), cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        jsonl = out / "episodes.jsonl"
        deadline = time.time() + 240
        while not (jsonl.exists() and len(jsonl.read_text().splitlines()) >= 100):
            assert proc.poll() is None and time.time() < deadline, "evaluate.py ended before it could be stopped"
            time.sleep(0.02)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 143, err[-3000:]
        kept = len(jsonl.read_text().splitlines())
        assert kept >= 100, kept
        if kept < 1000:
            break
        # The SIGTERM took effect after the LSTM's last episode, not the mid-policy stop this test is about: the 900
        # episodes after the 100th take about 2 s. Lost raises did that (`SigtermInterrupts.check`, tested in
        # test_interrupts.py); the retry is left for a test worker starved that long on a busy machine.
    else:
        pytest.fail("three evaluations ran past their LSTM episodes before SIGTERM reached them")

    again = _evaluate_args(base / "again", mlruns, *common, "eval.resume=true")
    search = f"paths.resume_search_dirs=[{base}]"
    resumed = subprocess.run([*again, search], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert not (base / "again" / "episodes.jsonl").exists(), "the episodes went on in the interrupted directory"
    seed_store(tmp_path / "ref" / "mlruns")
    reference = run_evaluation(compose_eval([*common, "eval.workers=1"], tmp_path / "ref"))
    assert _untimed_rows(jsonl) == _untimed_rows(tmp_path / "ref" / "out" / "episodes.jsonl")
    got = json.loads((out / "summary.json").read_text())
    for policy in ("lstm", "expert"):
        untimed = {k: v for k, v in got[policy].items() if not k.startswith("latency")}
        assert untimed == {k: v for k, v in reference[policy].items() if not k.startswith("latency")}, policy
    client = MlflowClient(f"sqlite:///{mlruns}/mlflow.db")
    (run,) = client.search_runs([client.get_experiment_by_name("swap-cubes").experiment_id])
    assert run.info.status == "FINISHED" and run.data.metrics["lstm/success_rate"] == got["lstm"]["success_rate"]

    refusals = (
        (["eval.seed=9"], "other", "eval.seed differs"),
        ([], "finished", "has finished"),
        ([search], "none", "no unfinished"),
    )
    for extra, name, words in refusals:
        cfg = compose_eval([*common, *extra, "eval.resume=true"], tmp_path / name)
        if name in ("other", "finished"):
            with open_dict(cfg):
                cfg.paths.output_dir = str(out)
        before = jsonl.read_text()
        with pytest.raises(ConfigError, match=words) as refused:
            run_evaluation(cfg)
        assert "\n" not in str(refused.value) and jsonl.read_text() == before
