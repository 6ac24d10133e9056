"""Going on with an interrupted evaluation (``eval.resume=true``): the episodes in its ``episodes.jsonl``, the
policies and sweep points in its ``summary.json``, and its MLflow run, all checked against what the evaluation is
(``evaluation.json``), so that a resumed evaluation ends as an uninterrupted one would. It is found in
``hydra.run.dir`` or, as train.py's ``resume=true`` finds a run, as the newest unfinished evaluation of this same
identity under ``paths.resume_search_dirs``."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from src.config.errors import ConfigError
from src.evaluation.report import NOT_POLICIES
from src.tracking.run_dirs import EVALUATION_FILE

EPISODES_FILE = "episodes.jsonl"
SUMMARY_FILE = "summary.json"
# eval.* keys that change how the episodes run, not which: left out of the identity.
NOT_IDENTITY = ("workers", "resume")


@dataclass
class Resumed:
    """What an interrupted evaluation had finished: per policy, its episode rows in order (``episodes``) or its
    whole summary (``summaries``), the sweep tables, and its MLflow run."""

    episodes: dict[str, list[dict]] = field(default_factory=dict)
    summaries: dict[str, dict] = field(default_factory=dict)
    sweeps: dict = field(default_factory=dict)
    mlflow_run_id: str | None = None


def identity(cfg: DictConfig) -> dict:
    """What decides an evaluation's episodes and results: the checkpoints, eval.* (but workers) and env.*."""
    flat = OmegaConf.to_container(cfg, resolve=True)
    found = {
        "checkpoint": str(cfg.checkpoint),
        "eval": {k: v for k, v in flat["eval"].items() if k not in NOT_IDENTITY},
        "env": {k: v for k, v in flat["env"].items() if k != "video"},
    }
    if flat.get("task") is not None:  # a task named on the command line (none: the checkpoint's)
        found["task"] = flat["task"]
    return found


def resume_dir(cfg: DictConfig, out_dir: Path) -> Path:
    """Where this evaluation writes: ``out_dir``, or with ``eval.resume=true`` and no evaluation in ``out_dir``, the
    newest unfinished evaluation with this identity under ``paths.resume_search_dirs`` (``out_dir`` if none)."""
    if not cfg.eval.get("resume") or (out_dir / EVALUATION_FILE).is_file():
        return out_dir
    want = identity(cfg)
    found = [
        p
        for root in cfg.paths.resume_search_dirs
        if Path(root).is_dir()
        for p in Path(root).glob(f"**/{EVALUATION_FILE}")
    ]
    for path in sorted(found, key=lambda p: p.stat().st_mtime, reverse=True):
        try:
            stored = json.loads(path.read_text())
        except (OSError, ValueError):  # a damaged record: not an evaluation this one can go on with
            continue
        if stored.get("identity") == want and not stored.get("finished"):
            return path.parent
    return out_dir


def load_resumable(cfg: DictConfig, out_dir: Path) -> Resumed | None:
    """With ``eval.resume=true``, what ``out_dir`` holds of this same evaluation; a `ConfigError` (one line) when it
    holds none or another one's. Reads only: nothing is written or removed here."""
    if not cfg.eval.get("resume"):
        return None
    path = out_dir / EVALUATION_FILE
    if not path.is_file():
        raise ConfigError(
            f"eval.resume=true: no unfinished evaluation with this checkpoint, eval.* and env.* is in {out_dir} or "
            f"under {list(cfg.paths.resume_search_dirs)}; set hydra.run.dir to the directory of the evaluation to "
            "resume, or leave eval.resume out"
        )
    try:
        stored = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"eval.resume=true: {path} cannot be read ({exc}); leave eval.resume out") from exc
    want = identity(cfg)
    if stored.get("identity") != want:
        diff = _first_difference(stored.get("identity", {}), want)
        raise ConfigError(
            f"eval.resume=true: {out_dir} holds another evaluation ({diff} differs); resume it with the same "
            "checkpoint, eval.* and env.* values, or use another hydra.run.dir"
        )
    if stored.get("finished"):
        raise ConfigError(
            f"eval.resume=true: the evaluation in {out_dir} has finished (its results are in {SUMMARY_FILE}); "
            "leave eval.resume out to run it again"
        )
    resumed = Resumed(mlflow_run_id=stored.get("mlflow_run_id"))
    summary_path = out_dir / SUMMARY_FILE
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(
                f"eval.resume=true: {summary_path} cannot be read ({type(exc).__name__}: {exc}); the evaluation "
                "cannot go on from it: leave eval.resume out, or use another hydra.run.dir"
            ) from exc
        resumed.summaries = {k: v for k, v in summary.items() if k not in NOT_POLICIES}
        resumed.sweeps = summary.get("sweeps", {})
    condition = ("failure_p", "disturb_p")
    for row in _rows(out_dir / EPISODES_FILE):
        episode = {k: v for k, v in row.items() if k not in ("policy", *condition)}
        resumed.episodes.setdefault(row["policy"], []).append(episode)
    for name, rows in resumed.episodes.items():
        if [r["episode"] for r in rows] != list(range(len(rows))):
            raise ConfigError(f"eval.resume=true: {out_dir / EPISODES_FILE} has {name}'s episodes out of order")
    return resumed


def start_output(cfg: DictConfig, out_dir: Path, resumed: Resumed | None, mlflow_run_id: str | None) -> None:
    """``out_dir`` ready for this evaluation: a new one starts with no episodes of an earlier one in the same
    directory; a resumed one keeps its rows, less a line torn by the kill. Records its identity and run."""
    episodes = out_dir / EPISODES_FILE
    if resumed is None:
        episodes.unlink(missing_ok=True)
    elif episodes.exists():
        rows = _rows(episodes)
        episodes.write_text("".join(json.dumps(r) + "\n" for r in rows))
    tracking_uri = cfg.logger.tracking_uri if cfg.get("logger") is not None else None
    record = {"identity": identity(cfg), "mlflow_run_id": mlflow_run_id, "tracking_uri": tracking_uri}
    (out_dir / EVALUATION_FILE).write_text(json.dumps(record, indent=1) + "\n")


def mark_finished(out_dir: Path) -> None:
    """Recorded once everything is written, so that a later ``eval.resume=true`` does not pick this one."""
    path = out_dir / EVALUATION_FILE
    record = json.loads(path.read_text())
    path.write_text(json.dumps({**record, "finished": True}, indent=1) + "\n")


def _rows(path: Path) -> list[dict]:
    """The JSON lines of ``path``. Only the last line may be unreadable (a kill tears the line being written): it is
    left out; an unreadable line before it is damage, refused with one line naming the file and the line."""
    if not path.is_file():
        return []
    lines = path.read_text().splitlines()
    rows = []
    for number, line in enumerate(lines, 1):
        try:
            rows.append(json.loads(line))
        except ValueError as exc:
            if number == len(lines):
                break
            raise ConfigError(
                f"eval.resume=true: {path} line {number} of {len(lines)} is not a JSON episode row ({exc}); only "
                "the last line may be torn by a kill, so this file was damaged: nothing was changed; repair or "
                "remove that line, or leave eval.resume out"
            ) from exc
        if not isinstance(rows[-1], dict):
            raise ConfigError(f"eval.resume=true: {path} line {number} is not a JSON object; nothing was changed")
    return rows


def _first_difference(stored: dict, want: dict, prefix: str = "") -> str:
    for key in sorted(set(stored) | set(want)):
        a, b = stored.get(key), want.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            found = _first_difference(a, b, f"{prefix}{key}.")
            if found:
                return found
        elif a != b:
            return f"{prefix}{key}"
    return ""
