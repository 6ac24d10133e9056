"""The evaluation run behind ``evaluate.py``: policies x conditions -> summaries -> MLflow."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from src.data.world import FailureModel
from src.evaluation import JsonlRecorder, evaluate_policy, markdown_table
from src.planner import CheckpointError, ExpertPolicy, Planner
from src.utils import tracking
from src.utils.validation import ConfigError, check_checkpoint_path

log = logging.getLogger(__name__)

TABLE_COLUMNS = [
    "policy", "success_rate", "success_ci_low", "success_ci_high", "steps_mean", "premature_end_rate",
    "timeout_rate", "injected_pick_slip", "recovered_pick_slip", "injected_misplace", "recovered_misplace",
    "disturbances", "latency_median_us", "latency_p99_us",
]  # fmt: skip
BASELINES = ("expert", "pddl")


def validate_eval_config(cfg: DictConfig) -> None:
    e = cfg.eval
    for key in ("failure_p", "pick_fail_p", "place_fail_p", "disturb_p"):
        v = e.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v < 1):
            raise ConfigError(f"eval.{key}={v!r} is not allowed; eval.{key} must be a number in [0, 1)")
    for key in ("episodes", "max_steps"):
        v = e.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(f"eval.{key}={v!r} is not allowed; eval.{key} must be an integer >= 1")
    unknown = [b for b in e.baselines or [] if b not in BASELINES]
    if unknown:
        raise ConfigError(f"eval.baselines={list(e.baselines)} is not allowed; choose from {list(BASELINES)}")
    if e.get("policy", "lstm") not in ("lstm", "expert"):
        raise ConfigError(f"eval.policy={e.policy!r} is not allowed; choose lstm or expert")
    if not isinstance(e.get("batched", False), bool):
        raise ConfigError(f"eval.batched={e.batched!r} is not allowed; eval.batched must be true or false")
    for key in ("failure_p", "disturb_p"):
        values = e.sweep.get(key)
        if values is not None and not all(isinstance(v, int | float) and 0 <= v < 1 for v in values):
            raise ConfigError(f"eval.sweep.{key}={list(values)} is not allowed; values must be numbers in [0, 1)")


def resolve_checkpoint(checkpoint, cfg: DictConfig) -> Path:
    """A local path, or ``runs:/<run_id>`` (the run's checkpoints/best.ckpt, fetched from MLflow)."""
    if isinstance(checkpoint, str) and checkpoint.startswith("runs:/"):
        import mlflow

        run_id = checkpoint.removeprefix("runs:/").strip("/").split("/")[0]
        try:
            path = mlflow.artifacts.download_artifacts(
                run_id=run_id, artifact_path="checkpoints", tracking_uri=cfg.logger.tracking_uri
            )
        except Exception as exc:
            raise ConfigError(f"checkpoint={checkpoint!r}: no checkpoints artifact for that run ({exc})") from exc
        found = sorted(Path(path).glob("best*.ckpt"))
        if not found:
            raise ConfigError(f"checkpoint={checkpoint!r}: the run has no best*.ckpt artifact")
        return found[0]
    return check_checkpoint_path(checkpoint)


def load_planner(checkpoint, cfg: DictConfig) -> Planner:
    path = resolve_checkpoint(checkpoint, cfg)
    try:
        return Planner.from_checkpoint(path)
    except CheckpointError as exc:
        raise ConfigError(f"checkpoint: {exc}") from exc


def failure_model(e: DictConfig, failure_p=None, disturb_p=None) -> FailureModel:
    p = e.failure_p if failure_p is None else failure_p
    pick = p if e.get("pick_fail_p") is None or failure_p is not None else e.pick_fail_p
    place = p if e.get("place_fail_p") is None or failure_p is not None else e.place_fail_p
    return FailureModel(pick, place, e.disturb_p if disturb_p is None else disturb_p)


def build_baseline(name: str, grid_size: int):
    if name == "expert":
        return ExpertPolicy(grid_size)
    from src.baselines.pddl_replanner import PDDLReplanner

    return PDDLReplanner()


def evaluate_grid(policy, episodes: int, fm: FailureModel, grid: int, e: DictConfig, record=None, progress=None):
    """One policy in one condition. With ``eval.batched``, the network and the expert step all
    episodes as one batch (`src.envs.batch_rollout`: other episodes for the seed, the same
    distribution, no per-episode records or latencies); the PDDL replanner always runs one by one."""
    if e.get("batched") and isinstance(policy, Planner | ExpertPolicy):
        from src.envs.batch_rollout import BatchExpert, BatchPlanner, rollout_batch, summarize_batch

        batch_policy = BatchPlanner(policy) if isinstance(policy, Planner) else BatchExpert(grid)
        return summarize_batch(rollout_batch(batch_policy, episodes, fm, grid, e.max_steps, e.seed))
    return evaluate_policy(policy, episodes, fm, grid, e.max_steps, e.seed, record=record, progress=progress)


def run_evaluation(cfg: DictConfig) -> dict:
    validate_eval_config(cfg)
    if cfg.env.name != "grid":
        from src.envs.robosuite_eval import run_robosuite_evaluation

        return run_robosuite_evaluation(cfg)
    planner = load_planner(cfg.checkpoint, cfg)
    extra = {label: load_planner(path, cfg) for label, path in (cfg.eval.compare_checkpoints or {}).items()}
    threads = cfg.threads or os.cpu_count() or 1
    torch.set_num_threads(threads)
    # The planner's hot path is NumPy: keep BLAS on the same thread budget (latency is per thread).
    from threadpoolctl import threadpool_limits

    threadpool_limits(threads)
    grid = planner.grid_size
    e = cfg.eval
    out_dir = Path(cfg.paths.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    policies = {"lstm": planner, **extra}
    policies.update({name: build_baseline(name, grid) for name in e.baselines or []})
    condition = {"failure_p": e.failure_p, "disturb_p": e.disturb_p}
    recorder_path = out_dir / "episodes.jsonl"
    results: dict = {"condition": {**condition, "episodes": e.episodes, "max_steps": e.max_steps, "seed": e.seed}}
    for name, policy in policies.items():
        rec = JsonlRecorder(recorder_path, name, condition)
        try:
            results[name] = evaluate_grid(policy, e.episodes, failure_model(e), grid, e, record=rec, progress=name)
        finally:
            rec.close()
        log.info("%s: success %.4f", name, results[name]["success_rate"])

    sweeps = run_sweeps(cfg, policies, grid)
    if sweeps:
        results["sweeps"] = sweeps
    write_reports(results, out_dir)
    log_to_mlflow(cfg, planner, results, out_dir)
    return results


def run_sweeps(cfg: DictConfig, policies: dict, grid: int) -> dict:
    """Success against eval.sweep.failure_p / disturb_p for every policy (PDDL included)."""
    e = cfg.eval
    sweeps = {}
    for key in ("failure_p", "disturb_p"):
        values = e.sweep.get(key)
        if not values:
            continue
        table = {}
        for name, policy in policies.items():
            rows = []
            for v in values:
                fm = failure_model(e, failure_p=v) if key == "failure_p" else failure_model(e, disturb_p=v)
                s = evaluate_grid(policy, e.sweep.episodes, fm, grid, e, progress=f"{name} {key}={v}")
                rows.append(
                    {
                        key: float(v),
                        **{k: s[k] for k in ("success_rate", "success_ci_low", "success_ci_high", "steps_mean")},
                    }
                )
            table[name] = rows
        sweeps[key] = table
    return sweeps


def write_reports(results: dict, out_dir: Path) -> None:
    (out_dir / "summary.json").write_text(json.dumps(results, indent=1))
    rows = [{"policy": k, **v} for k, v in results.items() if k not in ("condition", "sweeps")]
    c = results["condition"]
    md = ["# Closed-loop evaluation (grid world)\n",
          f"failure_p={c['failure_p']}, disturb_p={c['disturb_p']}, episodes={c['episodes']}, "
          f"max_steps={c['max_steps']}, seed={c['seed']}\n", markdown_table(rows, TABLE_COLUMNS), ""]  # fmt: skip
    for key, table in results.get("sweeps", {}).items():
        md.append(f"\n## Success against {key}\n")
        flat = [{"policy": name, **row} for name, rows_ in table.items() for row in rows_]
        md.append(
            markdown_table(flat, ["policy", key, "success_rate", "success_ci_low", "success_ci_high", "steps_mean"])
        )
        plot_sweep(key, table, out_dir / f"sweep_{key}.png")
    (out_dir / "summary.md").write_text("\n".join(md) + "\n")


def plot_sweep(key: str, table: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name, rows in table.items():
        xs = [r[key] for r in rows]
        ys = [r["success_rate"] for r in rows]
        err = [
            [r["success_rate"] - r["success_ci_low"] for r in rows],
            [r["success_ci_high"] - r["success_rate"] for r in rows],
        ]
        ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, label=name)
    ax.set_xlabel(key)
    ax.set_ylabel("closed-loop success rate")
    ax.set_ylim(min(0.5, ax.get_ylim()[0]), 1.01)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    fig.savefig(path.with_suffix(".pdf"))
    plt.close(fig)


def log_to_mlflow(cfg: DictConfig, planner: Planner, results: dict, out_dir: Path, extra_artifacts=()) -> str | None:
    """An evaluation run, tagged with the training run it evaluates; summaries as artifacts."""
    if cfg.get("logger") is None:
        return None
    from mlflow.tracking import MlflowClient

    exp_id = tracking.ensure_experiment(
        cfg.logger.tracking_uri, cfg.logger.experiment_name, cfg.logger.artifact_location
    )
    client = MlflowClient(cfg.logger.tracking_uri)
    tags = {**tracking.run_tags(), "run_type": "eval", "env": cfg.env.name}
    train_run = planner.metadata.get("mlflow_run_id")
    if train_run:
        tags["training_run_id"] = train_run
    run = client.create_run(exp_id, run_name=f"eval-{cfg.env.name}", tags=tags)
    rid = run.info.run_id
    try:
        flat = OmegaConf.to_container(cfg, resolve=True)
        params = {f"eval.{k}": str(v) for k, v in flat["eval"].items()}
        params["checkpoint"] = str(cfg.checkpoint)
        for k, v in params.items():
            client.log_param(rid, k, v[:6000])
        for name, summary in results.items():
            if name in ("condition", "sweeps") or not isinstance(summary, dict):
                continue
            for k, v in summary.items():
                if isinstance(v, int | float) and not isinstance(v, bool):
                    client.log_metric(rid, f"{name}/{k}", float(v))
        paths = sorted(out_dir.glob("summary.*")) + sorted(out_dir.glob("sweep_*")) + [out_dir / "episodes.jsonl"]
        for path in paths + list(extra_artifacts):
            if path.exists():
                client.log_artifact(rid, str(path))
        client.set_terminated(rid, "FINISHED")
    except BaseException:
        client.set_terminated(rid, "FAILED")
        raise
    results["mlflow_run_id"] = rid
    return rid
