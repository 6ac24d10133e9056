"""What an evaluation's directory holds, kept safe: a damaged episode row is refused (only a torn last line is
dropped), an unreadable summary is one line, one process works in a directory at a time, and the MLflow run of an
evaluation whose process died is closed KILLED by the next evaluate.py or train.py."""

from __future__ import annotations

import json

import pytest
from mlflow.tracking import MlflowClient
from omegaconf import open_dict

from src.config.errors import ConfigError
from src.evaluation.run import run_evaluation
from src.tracking.run_dirs import EVALUATION_FILE, RunDirLock, mark_orphans_killed
from tests.helpers import compose_eval, compose_train

EPISODES = 30


def _interrupted(tiny_checkpoint, tmp_path, *extra: str):
    """An evaluation of 30 episodes, then made to look killed before it finished (its record not marked finished):
    its config, directory and episode file."""
    cfg = compose_eval([f"checkpoint={tiny_checkpoint}", f"eval.episodes={EPISODES}", "eval.baselines=[]", *extra],
                       tmp_path)  # fmt: skip
    first = run_evaluation(cfg)
    out = tmp_path / "out"
    record = json.loads((out / EVALUATION_FILE).read_text())
    (out / EVALUATION_FILE).write_text(json.dumps({k: v for k, v in record.items() if k != "finished"}))
    with open_dict(cfg):
        cfg.eval.resume = True
    return cfg, out, first


def test_a_damaged_episode_row_is_refused_and_nothing_is_deleted(tiny_checkpoint, tmp_path):
    cfg, out, _ = _interrupted(tiny_checkpoint, tmp_path, "~logger")
    jsonl = out / "episodes.jsonl"
    lines = jsonl.read_text().splitlines()
    lines[10] = "{not json"
    jsonl.write_text("\n".join(lines) + "\n")
    before = jsonl.read_bytes()
    with pytest.raises(ConfigError, match=r"episodes.jsonl line 11 of 30 is not a JSON episode row") as info:
        run_evaluation(cfg)
    assert "\n" not in str(info.value) and jsonl.read_bytes() == before


def test_a_torn_last_row_is_dropped_and_the_result_is_unchanged(tiny_checkpoint, tmp_path):
    cfg, out, first = _interrupted(tiny_checkpoint, tmp_path, "~logger")
    jsonl = out / "episodes.jsonl"
    lines = jsonl.read_text().splitlines()[:20]
    jsonl.write_text("\n".join(lines) + "\n" + lines[-1][:-1][:40])  # 20 rows, then a torn 21st
    (out / "summary.json").unlink()
    again = run_evaluation(cfg)
    assert again["lstm"]["episodes"] == EPISODES and again["lstm"]["success_rate"] == first["lstm"]["success_rate"]
    assert len(jsonl.read_text().splitlines()) == EPISODES


def test_an_unreadable_summary_is_one_line(tiny_checkpoint, tmp_path):
    cfg, out, _ = _interrupted(tiny_checkpoint, tmp_path, "~logger")
    text = (out / "summary.json").read_text()
    (out / "summary.json").write_text(text[: len(text) // 2])
    with pytest.raises(ConfigError, match=r"summary.json cannot be read \(JSONDecodeError") as info:
        run_evaluation(cfg)
    assert "\n" not in str(info.value)


def test_a_second_process_in_an_evaluation_directory_is_refused(tiny_checkpoint, tmp_path):
    cfg, out, _ = _interrupted(tiny_checkpoint, tmp_path, "~logger")
    rows = (out / "episodes.jsonl").read_bytes()
    held = RunDirLock(out)
    assert held.acquire()
    try:
        with pytest.raises(ConfigError, match=r"is in use by another evaluate.py \(pid \d+\)"):
            run_evaluation(cfg)
    finally:
        held.release()
    assert (out / "episodes.jsonl").read_bytes() == rows


def test_a_dead_evaluations_run_is_marked_killed_by_the_next_start(tiny_checkpoint, tmp_path, seeded_store):
    cfg, out, first = _interrupted(tiny_checkpoint, tmp_path)
    client = MlflowClient(cfg.logger.tracking_uri)
    run_id = first["mlflow_run_id"]
    client.update_run(run_id, status="RUNNING")  # as a kill -9 leaves it
    held = RunDirLock(out)
    assert held.acquire()  # a live process's evaluation is left alone
    search = [f"paths.mlruns_dir={tmp_path}/mlruns", f"paths.resume_search_dirs=[{tmp_path}]"]
    train_cfg = compose_train(search, tmp_path / "train")
    assert mark_orphans_killed(train_cfg) == []
    held.release()
    assert mark_orphans_killed(train_cfg) == [run_id], "what train.py runs first finds the dead evaluation"
    assert client.get_run(run_id).info.status == "KILLED"
    client.update_run(run_id, status="RUNNING")
    other = compose_eval([f"checkpoint={tiny_checkpoint}", "eval.episodes=2", "eval.baselines=[]"], tmp_path / "next")
    with open_dict(other):
        other.paths.resume_search_dirs, other.paths.mlruns_dir = [str(tmp_path)], str(tmp_path / "mlruns")
    run_evaluation(other)
    assert client.get_run(run_id).info.status == "KILLED", "and so does the next evaluate.py"
