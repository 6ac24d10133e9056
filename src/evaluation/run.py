"""The evaluation run behind ``evaluate.py``: policies x conditions in one env -> summaries -> MLflow.

`evaluate_command` is what ``evaluate.py``'s ``main`` calls; `run_evaluation` is what it runs, and what the tests
call in-process. The grid and the arm go through the same steps: build the env from ``cfg.env``, evaluate every
policy on the same seeded episodes (`evaluate_policy`), sweep, write the reports, log the run. Light to import:
torch and MLflow load after the start-up checks, so a bad value fails at once.
"""

from __future__ import annotations

import logging
import signal
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import hydra
from hydra.errors import InstantiationException
from omegaconf import DictConfig, OmegaConf, open_dict

from src.config.cores import usable_cores
from src.config.errors import ConfigError, exit_on_config_error
from src.envs.base import EnvConfigError
from src.evaluation.checks import check_eval_config
from src.evaluation.episodes import evaluate_batch, evaluate_policy
from src.evaluation.parallel import EpisodePool
from src.evaluation.recording import JsonlRecorder, video_watch
from src.evaluation.report import SWEEP_COLUMNS, plot_sweeps, write_reports
from src.evaluation.resume import (
    EPISODES_FILE,
    EVALUATION_FILE,
    Resumed,
    load_resumable,
    mark_finished,
    resume_dir,
    start_output,
)
from src.policies.baselines import build_baseline
from src.policies.expert import BatchExpert, ExpertPolicy
from src.task.spec import TaskError, TaskSpec, as_spec
from src.task.world import WIDE_FIELDS, FailureModel, failure_model

if TYPE_CHECKING:
    from src.policies.lstm import Planner
    from src.tracking.runs import EvaluationRun

log = logging.getLogger(__name__)


def load_planner(checkpoint, cfg: DictConfig) -> Planner:
    """The checkpoint (a path or ``runs:/<id>``) as a `Planner`; any problem with it is a `ConfigError`."""
    from src.policies.checkpoint import CheckpointError, resolve_checkpoint
    from src.policies.lstm import Planner

    if checkpoint is None or str(checkpoint) == "":
        raise ConfigError("checkpoint is not set; pass checkpoint=<path to a .ckpt file> or checkpoint=runs:/<run id>")
    tracking_uri = cfg.logger.tracking_uri if cfg.get("logger") else None
    try:
        path = resolve_checkpoint(checkpoint, tracking_uri)
        planner = Planner.from_checkpoint(path)
    except CheckpointError as exc:
        raise ConfigError(f"checkpoint={str(checkpoint)!r}: {exc}") from exc
    planner.metadata["checkpoint_path"] = str(path)  # what worker processes load (runs:/ and models:/ resolved)
    return planner


# The episode budget (eval.max_steps: null) of a task: the swap's 100 decisions, 50 per cube for a permute task.
SWAP_MAX_STEPS, STEPS_PER_CUBE = 100, 50


def eval_task(cfg: DictConfig, planner: Planner) -> TaskSpec:
    """The task the evaluation runs: ``task`` if the config names one, else the checkpoint's; a `ConfigError` for
    one the checkpoint cannot run (another task, more cubes than a slots network has, another TEMP count)."""
    node = cfg.get("task")
    try:
        task = planner.task if node is None else as_spec(node)
        task.check(planner.grid_size)
    except (TaskError, TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from exc
    trained = planner.task
    if trained.is_swap != task.is_swap:
        what = "task=swap" if task.is_swap else f"task={task.name} with {task.n_max} cubes"
        raise ConfigError(
            f"checkpoint={str(cfg.checkpoint)!r} was trained on task={trained.name}; it cannot be evaluated on "
            f"{what}: evaluate it on its own task (leave task out) or pass a checkpoint of that task"
        )
    lo, hi = planner.cube_range
    if not task.is_swap and not lo <= min(task.n_cubes) <= task.n_max <= hi:
        raise ConfigError(
            f"task.n_cubes={list(task.n_cubes)} is not allowed for checkpoint={str(cfg.checkpoint)!r}: its network "
            f"({planner.encoder.name} encoding) takes {lo} to {hi} cubes; use encoding=set for any count"
        )
    if not task.is_swap and task.n_temps != trained.n_temps:
        raise ConfigError(
            f"task.n_temps={task.n_temps} is not allowed for checkpoint={str(cfg.checkpoint)!r}: it was trained with "
            f"{trained.n_temps}"
        )
    return task


def failure_shape(e: DictConfig, planner: Planner) -> dict:
    """Where ``eval/failures`` (the profile) puts failed and disturbed cubes: its `WIDE_FIELDS`, each null one
    taken from the checkpoint's training data (the paper's model where the checkpoint does not record it)."""
    trained = planner.metadata.get("failures") or {}
    chosen = {k: e.failures.get(k) for k in WIDE_FIELDS}
    return {k: (trained.get(k) if v is None else v) for k, v in chosen.items()}


def eval_failures(e: DictConfig, planner: Planner) -> FailureModel:
    """``eval.*`` rates in the profile's shape (`failure_shape`): the failure model of every policy's episodes."""
    return failure_model(
        e.failure_p, e.get("pick_fail_p"), e.get("place_fail_p"), e.disturb_p, **failure_shape(e, planner)
    )


def swept(failures: FailureModel, key: str, value: float) -> FailureModel:
    """``failures`` at one point of ``eval.sweep.<key>``: a swept ``failure_p`` replaces both per-kind rates."""
    if key == "failure_p":
        return replace(failures, pick_fail_p=value, place_fail_p=value)
    return replace(failures, disturb_p=value)


def eval_device(device: str) -> str:
    """``eval.device`` as a torch device: auto is CUDA where torch sees a GPU, else the CPU."""
    if device == "auto":
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


def build_env(cfg: DictConfig, grid_size: int, task: TaskSpec | None = None):
    """``cfg.env`` instantiated for the checkpoint's grid and the task; a scene that cannot be built is a
    `ConfigError`."""
    if cfg.env.get("grid_size") not in (None, grid_size):
        raise ConfigError(f"env.grid_size={cfg.env.grid_size} differs from the checkpoint's grid size {grid_size}")
    settings = (task or TaskSpec()).settings()
    extra = {"task": settings} if settings else {}  # the swap's env config stays as it was
    try:
        return hydra.utils.instantiate(cfg.env, grid_size=grid_size, _convert_="all", **extra)
    except InstantiationException as exc:  # Hydra wraps what the env raised
        if isinstance(exc.__cause__, EnvConfigError):
            raise ConfigError(str(exc.__cause__)) from exc
        raise


def evaluate_condition(policy, env, episodes: int, fm: FailureModel, e: DictConfig, **episode_kwargs) -> dict:
    """One policy in one condition. With ``eval.batched`` (grid only), the network and the expert step all
    episodes as one batch (other episodes for the seed, the same distribution, no per-episode records or
    latencies); the PDDL replanner always runs one episode at a time."""
    from src.policies.lstm import BatchPlanner, Planner

    if e.get("batched") and isinstance(policy, Planner | ExpertPolicy):
        task = getattr(env, "task", None)
        if isinstance(policy, Planner):
            batch = BatchPlanner(policy, eval_device(e.get("device", "auto")))
        else:
            batch = BatchExpert(env.grid_size, task)
        return evaluate_batch(batch, episodes, fm, env.grid_size, e.max_steps, e.seed, task)
    return evaluate_policy(policy, env, episodes, fm, e.max_steps, e.seed, **episode_kwargs)


def episode_pool(cfg: DictConfig, env, policies: dict, out_dir: Path) -> EpisodePool | None:
    """``eval.workers`` processes for the episodes; null means every core this process may use on the arm and one on
    the grid, whose episodes take microseconds (a process would cost more than it saves)."""
    workers = cfg.eval.get("workers")
    if workers is None:
        workers = usable_cores() if env.name != "grid" else 1
    if workers <= 1:
        return None
    from src.policies.lstm import Planner

    builders = {}
    for name, policy in policies.items():
        if isinstance(policy, Planner):
            builders[name] = ("checkpoint", policy.metadata["checkpoint_path"])
        else:
            builders[name] = (name, env.grid_size)
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    task = getattr(env, "task", None)
    if task is not None and not task.is_swap:
        env_cfg["task"] = task.settings()
    return EpisodePool(int(workers), env_cfg, env.grid_size, builders, out_dir)


def evaluate_command(cfg: DictConfig) -> None:
    """`run_evaluation` as a command runs it: a user's bad value is one line and exit status 2, a tracking server
    that stopped answering or failed one line and exit status 1 (not the user's mistake)."""
    from src.tracking.store import TrackingServerUnavailable

    try:
        exit_on_config_error(run_evaluation, cfg)
    except TrackingServerUnavailable as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)


def run_evaluation(cfg: DictConfig) -> dict:
    """Every policy on the same seeded episodes, then the sweeps; the summary is rewritten, and the MLflow run
    gets the metrics, as each policy and sweep point finishes. SIGTERM or Ctrl-C keeps what is done (summary,
    MLflow run KILLED; SIGTERM exits 143); a crash keeps it too (FAILED). Checked before torch, MLflow and robosuite
    load (seconds)."""
    check_eval_config(cfg)
    import torch

    from src.tracking.run_dirs import RunDirLock
    from src.tracking.store import bound_http_retries, check_server_answers

    tracking_uri = cfg.logger.tracking_uri if cfg.get("logger") is not None else None
    bound_http_retries(tracking_uri)
    check_server_answers(tracking_uri)  # a server that never answers: one line now, not after MLflow's retries
    planner = load_planner(cfg.checkpoint, cfg)
    task = eval_task(cfg, planner)
    if cfg.eval.get("max_steps") is None:  # the task's budget, recorded as such
        with open_dict(cfg):
            cfg.eval.max_steps = SWAP_MAX_STEPS if task.is_swap else STEPS_PER_CUBE * task.n_max
    extra = {label: load_planner(path, cfg) for label, path in (cfg.eval.compare_checkpoints or {}).items()}
    threads = cfg.threads or usable_cores()
    torch.set_num_threads(threads)
    # The planner's hot path is NumPy: keep BLAS on the same thread budget (latency is per thread).
    from threadpoolctl import threadpool_limits

    threadpool_limits(threads)
    out_dir = resume_dir(cfg, Path(cfg.paths.output_dir))
    lock = RunDirLock(out_dir)  # one process per evaluation directory, as per training run directory
    if not lock.acquire():
        raise ConfigError(
            f"{out_dir} is in use by another evaluate.py (pid {lock.owner()}); wait for it to end, or use another "
            "hydra.run.dir"
        )
    try:
        return _run_locked(cfg, planner, task, extra, out_dir)
    except Exception as exc:
        from src.tracking.store import server_unavailable

        started = (out_dir / EVALUATION_FILE).is_file()  # written once its MLflow run exists
        failing = server_unavailable(exc, tracking_uri, run_started=started, resume="eval.resume=true")
        if failing is None:
            raise
        raise failing from exc
    finally:
        lock.release()


def _run_locked(cfg: DictConfig, planner: Planner, task: TaskSpec, extra: dict, out_dir: Path) -> dict:
    from src.tracking.run_dirs import mark_orphans_killed
    from src.tracking.runs import SigtermInterrupts

    e = cfg.eval
    resumed = load_resumable(cfg, out_dir)  # before anything is written: a wrong resume is refused
    mark_orphans_killed(cfg)  # evaluations and training runs whose process died are closed KILLED
    if resumed is not None and out_dir != Path(cfg.paths.output_dir):
        log.info("eval.resume=true: going on with the interrupted evaluation in %s", out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    policies = {"lstm": planner, **extra}
    policies.update({name: build_baseline(name, planner.grid_size, task) for name in e.baselines or []})

    env = build_env(cfg, planner.grid_size, task)
    if e.batched and env.name != "grid":
        env.close()
        raise ConfigError(f"eval.batched=true steps grid episodes as arrays; it does not run on env={env.name}")
    condition = {"failure_p": e.failure_p, "disturb_p": e.disturb_p}
    failures = eval_failures(e, planner)
    results: dict = {
        "condition": {
            "env": env.name,
            **condition,
            # The failure profile, and what it resolved to (the rates are failure_p and disturb_p).
            "failures": {"profile": e.failures.name, **failures.settings()},
            "episodes": e.episodes,
            "max_steps": e.max_steps,
            "seed": e.seed,
            **({"task": task.settings()} if not task.is_swap else {}),
            **({"robot": env.robot} if hasattr(env, "robot") else {}),
            **({"observer": env.observer_kind} if hasattr(env, "observer_kind") else {}),
            **({"detector": env.detector_kind} if getattr(env, "detector_kind", None) else {}),
            **({"board": env.board_kind} if getattr(env, "board_kind", None) else {}),
            **({"distractors": env.distractors} if getattr(env, "distractors", 0) else {}),
            **({"randomised": True} if getattr(env, "randomised", False) else {}),
            **({"robot_paint": env.robot_paint} if getattr(env, "robot_paint", 0) else {}),
        },
    }
    try:
        run = open_evaluation_run(cfg, planner, env.name, resumed.mlflow_run_id if resumed else None)
        start_output(cfg, out_dir, resumed, run.run_id if run else None)
    except BaseException:
        env.close()
        raise
    with SigtermInterrupts() as sigterm:
        try:
            try:
                _evaluate_all(
                    cfg, env, policies, results, condition, failures, out_dir, run, resumed or Resumed(), sigterm
                )
            finally:
                env.close()
        except BaseException as exc:
            # What finished is kept: the summary of the finished policies and sweep points, and the MLflow run.
            reports = write_reports(results, out_dir)
            if run is not None:
                interrupted = isinstance(exc, KeyboardInterrupt)
                try:
                    run.finish(_artifacts(out_dir, reports), None, "KILLED" if interrupted else "FAILED")
                except Exception as closing:  # a server that fails its requests fails this one too
                    from src.tracking.store import server_unavailable

                    if server_unavailable(closing, cfg.logger.tracking_uri) is None:
                        raise
            if sigterm.received:
                raise SystemExit(128 + signal.SIGTERM) from exc
            raise
    # The numbers first: written and logged before any figure is drawn, so a plot can never lose them.
    reports = write_reports(results, out_dir)
    if run is None:
        plot_sweeps(results, out_dir)
    else:
        run.finish(_artifacts(out_dir, reports), lambda: plot_sweeps(results, out_dir))
        results["mlflow_run_id"] = run.run_id
    mark_finished(out_dir)
    return results


def _evaluate_all(
    cfg,
    env,
    policies: dict,
    results: dict,
    condition: dict,
    failures: FailureModel,
    out_dir: Path,
    run,
    resumed: Resumed,
    sigterm,
):
    """The policies, then the sweeps, into ``results``; the summary rewritten after each, with a SIGTERM held
    until a result, its summary and its metrics are all in. What ``resumed`` had finished is taken as it was:
    whole policies and sweep points, and each policy's first episodes."""
    e = cfg.eval
    watch = video_watch(env, out_dir)
    filmed = getattr(env, "video", {}).get("policy", "lstm")
    pool = episode_pool(cfg, env, policies, out_dir)
    if resumed.sweeps:
        results["sweeps"] = resumed.sweeps
    try:
        for name, policy in policies.items():
            if name in resumed.summaries:
                results[name] = resumed.summaries[name]
                continue
            rec = JsonlRecorder(out_dir / EPISODES_FILE, name, condition)
            try:
                summary = evaluate_condition(
                    policy,
                    env,
                    e.episodes,
                    failures,
                    e,
                    record=rec,
                    progress=f"{env.name} {name}",
                    name=name,
                    pool=pool,
                    watch=watch if name == filmed else None,
                    done=resumed.episodes.get(name),
                    after_episode=sigterm.check,
                )
            finally:
                rec.close()
            with sigterm.held():
                results[name] = summary
                _publish(results, out_dir, run, policy_metrics(name, summary))
            log.info("%s: success %.4f", name, summary["success_rate"])
        run_sweeps(e, failures, policies, env, pool, results, out_dir, run, sigterm)
    finally:
        if pool is not None:
            pool.close()


def run_sweeps(
    e: DictConfig, failures: FailureModel, policies: dict, env, pool, results: dict, out_dir: Path, run, sigterm
) -> None:
    """Success against eval.sweep.failure_p / disturb_p for every policy (PDDL included), into
    ``results["sweeps"]``: each point is in the summary (and the MLflow run, stepped by its index) as it finishes."""
    for key in ("failure_p", "disturb_p"):
        values = e.sweep.get(key)
        if not values:
            continue
        table = results.setdefault("sweeps", {}).setdefault(key, {})
        for name, policy in policies.items():
            rows = table.setdefault(name, [])
            for index, v in enumerate(values):
                if index < len(rows):  # finished before an interruption (eval.resume=true)
                    continue
                s = evaluate_condition(
                    policy,
                    env,
                    e.sweep.episodes,
                    swept(failures, key, v),
                    e,
                    progress=f"{name} {key}={v}",
                    name=name,
                    pool=pool,
                    after_episode=sigterm.check,
                )
                with sigterm.held():
                    rows.append({key: float(v), **{k: s[k] for k in SWEEP_COLUMNS}})
                    _publish(
                        results, out_dir, run, {f"{name}/sweep_{key}/{k}": float(s[k]) for k in SWEEP_COLUMNS}, index
                    )


def _publish(results: dict, out_dir: Path, run, metrics: dict[str, float], step: int = 0) -> None:
    """What just finished, kept: the summary rewritten with it, and its metrics in the MLflow run."""
    write_reports(results, out_dir)
    if run is not None:
        run.log_metrics(metrics, step=step)


def policy_metrics(name: str, summary: dict) -> dict[str, float]:
    """A policy's summary as MLflow metrics, ``<policy>/<key>``: its numbers, not its flags or tables."""
    return {
        f"{name}/{k}": float(v) for k, v in summary.items() if isinstance(v, int | float) and not isinstance(v, bool)
    }


def open_evaluation_run(
    cfg: DictConfig, planner: Planner, env_name: str, resume_run_id: str | None = None
) -> EvaluationRun | None:
    """The evaluation's MLflow run (None with ``logger`` off), tagged with the training run it evaluates; with
    ``resume_run_id``, the interrupted evaluation's run."""
    from src.tracking.runs import EvaluationRun, hydra_tags

    if cfg.get("logger") is None:
        return None
    tags = {"run_type": "eval", "env": env_name, **hydra_tags()}
    if planner.metadata.get("mlflow_run_id"):
        tags["training_run_id"] = planner.metadata["mlflow_run_id"]
    flat = OmegaConf.to_container(cfg, resolve=True)
    params = {f"eval.{k}": str(v) for k, v in flat["eval"].items()}
    params.update({f"env.{k}": str(v) for k, v in flat["env"].items() if k != "_target_"})
    params["checkpoint"] = str(cfg.checkpoint)
    return EvaluationRun(cfg.logger, tags, params, resume_run_id)


def _artifacts(out_dir: Path, reports: list[Path]) -> list[Path]:
    return [*reports, out_dir / EPISODES_FILE, *sorted(out_dir.glob("episode_*"))]
