"""evaluate.py env=robosuite: the same pipeline as the grid (baselines, sweeps, summaries), plus a video."""

from __future__ import annotations

import json

import imageio.v2 as imageio
import pytest
from mlflow.tracking import MlflowClient
from omegaconf import open_dict

from src.evaluation.run import run_evaluation
from tests.helpers import compose_eval

# evaluate.py on the arm.
pytestmark = pytest.mark.slow


def _evaluate(tmp_path, name: str, *overrides: str) -> dict:
    """What ``python evaluate.py <overrides>`` runs, in this process, into ``tmp_path/name`` and the store
    ``tmp_path/mlruns``; the summary it wrote."""
    cfg = compose_eval(list(overrides), tmp_path / name)
    with open_dict(cfg):
        cfg.paths.output_dir = str(tmp_path / name)
        cfg.paths.mlruns_dir = str(tmp_path / "mlruns")
    run_evaluation(cfg)
    return json.loads((tmp_path / name / "summary.json").read_text())


TIMING_KEYS = ("wall_s", "latency_ns_median", "primitive_wall_s")


def _episode_rows(out) -> list[dict]:
    """episodes.jsonl without the wall-clock fields, which differ on every run."""
    lines = (out / "episodes.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(x).items() if k not in TIMING_KEYS} for x in lines]


@pytest.mark.renders
@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_arm_and_grid_write_one_summary_and_workers_keep_the_episodes(tiny_checkpoint, tmp_path):
    """The arm writes the grid's summary plus its own fields, with baselines, sweeps and a video; and each
    worker builds its own env with episode i seeded by (eval.seed, i), so two workers give the episodes that one
    worker gives (video and sweeps on or off, other policies evaluated beside it or not)."""
    common = [
        f"checkpoint={tiny_checkpoint}",
        "eval.failure_p=0.3",
        "eval.seed=3",
        "eval.baselines=[expert]",
        "eval.max_steps=12",
    ]
    grid = _evaluate(tmp_path, "grid", *common, "eval.sweep.failure_p=[0.0,0.5]", "eval.episodes=20")
    arm = _evaluate(
        tmp_path,
        "arm",
        *common,
        # One point without failures: what a sweep writes, with two episodes of arm time (the expert's the shortest).
        "eval.sweep.failure_p=[0.0]",
        "eval.sweep.episodes=1",
        "env=robosuite",
        "eval.episodes=2",
        "env.video.episodes=[1]",  # the second episode alone, by its index
        "env.video.policy=expert",
        "env.video.every=5",
        "env.video.width=160",
        "env.video.height=120",
        "eval.workers=2",
    )
    # One worker, the LSTM alone (its episodes do not depend on the other policies evaluated).
    lstm_alone = [o for o in common if not o.startswith("eval.baselines")] + ["eval.baselines=[]"]
    _evaluate(tmp_path, "w1", *lstm_alone, "env=robosuite", "eval.episodes=2", "eval.workers=1")

    assert set(arm) == set(grid) == {"condition", "lstm", "expert", "sweeps"}
    for policy in ("lstm", "expert"):
        assert set(grid[policy]) <= set(arm[policy]), set(grid[policy]) - set(arm[policy])
    assert {"physical_failures", "pick_wall_s_median", "place_wall_s_median"} <= set(arm["expert"])
    assert arm["condition"]["env"] == "robosuite" and arm["condition"]["failure_p"] == 0.3
    expert = arm["expert"]
    assert expert["success_rate"] == 1.0, expert
    assert expert["injected_pick_slip"] + expert["injected_misplace"] > 0  # eval.failure_p reaches the arm
    assert expert["recovered_pick_slip"] == expert["injected_pick_slip"]
    assert [r["failure_p"] for r in arm["sweeps"]["failure_p"]["expert"]] == [0.0]

    out = tmp_path / "arm"
    rows = _episode_rows(out)
    assert len(rows) == 4 and {r["policy"] for r in rows} == {"lstm", "expert"}
    assert [r for r in rows if r["policy"] == "lstm"] == _episode_rows(tmp_path / "w1"), "one worker ran others"
    assert any(r["injected"]["pick_slip"] + r["injected"]["misplace"] for r in rows)
    assert set(json.loads((out / "episodes.jsonl").read_text().splitlines()[0])) == set(
        json.loads((tmp_path / "grid" / "episodes.jsonl").read_text().splitlines()[0])
    ) | {"primitive_wall_s", "sim_s"}
    frames = imageio.mimread(out / "episode_001.mp4", memtest=False)
    assert len(frames) > 20 and frames[0].shape == (120, 160, 3)
    assert not (out / "episode_000.mp4").exists()
    client = MlflowClient(f"sqlite:///{tmp_path}/mlruns/mlflow.db")
    runs = client.search_runs([client.get_experiment_by_name("swap-cubes").experiment_id], "tags.env = 'robosuite'")
    with_video = [r for r in runs if r.data.params.get("eval.workers") == "2"]
    arts = {a.path for a in client.list_artifacts(with_video[0].info.run_id)}
    assert {"episode_001.mp4", "episode_001_final.png", "summary.json", "sweep_failure_p.png"} <= arts


@pytest.mark.renders
@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_evaluate_with_the_camera_observer_reports_what_the_camera_read(tiny_checkpoint, tmp_path):
    """evaluate.py env=robosuite env.observer=camera: the summary counts the observations, the perception errors
    and the reobservations, episodes.jsonl keeps each observation's record, and the video is drawn."""
    summary = _evaluate(
        tmp_path,
        "cam",
        f"checkpoint={tiny_checkpoint}",
        "env=robosuite",
        "env.observer=camera",
        "eval.episodes=1",
        "eval.failure_p=0.0",
        "eval.baselines=[expert]",
        "eval.max_steps=12",
        "eval.workers=1",
        "env.video.episodes=1",
        "env.video.policy=expert",
        "env.video.every=10",
        "env.video.width=160",
        "env.video.height=120",
    )
    assert summary["condition"]["observer"] == "camera" and summary["condition"]["board"] == "model"
    expert = summary["expert"]
    assert expert["success_rate"] == 1.0 and expert["perception_errors"] == 0, expert
    assert expert["observations"] >= 6 and expert["reobservations"] > 0
    rows = [json.loads(x) for x in (tmp_path / "cam" / "episodes.jsonl").read_text().splitlines()]
    by_policy = {r["policy"]: r for r in rows}
    assert len(by_policy["expert"]["perception"]) == expert["observations"]
    assert sum(r["looks"] - 1 for r in by_policy["expert"]["perception"]) == expert["reobservations"]
    assert {"perception", "perception_errors", "reobservations"} <= set(by_policy["lstm"])
    frames = imageio.mimread(tmp_path / "cam" / "episode_000.mp4", memtest=False)
    assert len(frames) > 5 and frames[0].shape == (120, 160, 3)
