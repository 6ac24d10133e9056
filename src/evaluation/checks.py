"""Start-up checks of an evaluation config: every key evaluate.py reads, before any env, data or MLflow run."""

from __future__ import annotations

from numbers import Integral, Real

from omegaconf import DictConfig, ListConfig, OmegaConf

from src.config.checks import check_failure_shape, check_int, check_logger, check_prob
from src.config.errors import ConfigError
from src.envs.arm.settings import check_observer, filmed_episodes
from src.envs.base import EnvConfigError
from src.policies.baselines import BASELINES
from src.policies.checkpoint_path import CheckpointError, local_checkpoint
from src.task.spec import TaskError, as_spec

DEVICES = ("auto", "cpu", "cuda")
MAX_GRID = 256  # no grid is bigger (the training checks): what a task is checked against before the checkpoint's
NOT_POLICY_KEYS = ("condition", "sweeps", "mlflow_run_id")  # summary.json's other top-level keys


def check_task_settings(cfg: DictConfig) -> None:
    """The ``task`` node, where the command line names one, as far as it can be checked without the checkpoint's
    grid (which `src.evaluation.run.eval_task` checks it against)."""
    node = cfg.get("task")
    if node is None:
        return
    if not isinstance(node, DictConfig):
        raise ConfigError(f"task={node!r} is not allowed; choose task=swap or task=permute")
    try:
        as_spec(node).check(grid_size=MAX_GRID)
    except (TaskError, TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from exc


def check_eval_config(cfg: DictConfig) -> None:
    """Raise `ConfigError` for the first invalid ``eval.*`` key, checkpoint path that is no file, or
    ``env.observer`` / ``env.perception`` key of the arm (the env's other keys need its scene: they are checked as
    it is built)."""
    e = cfg.eval
    for key in ("failure_p", "pick_fail_p", "place_fail_p", "disturb_p"):
        check_prob(cfg, f"eval.{key}")
    check_failure_shape(cfg, "eval.failures")
    check_int(cfg, "eval.episodes", 1)
    if e.get("max_steps") is not None:
        check_int(cfg, "eval.max_steps", 1, " (or null: the task's budget)")
    check_task_settings(cfg)
    check_int(cfg, "eval.seed", 0)
    if cfg.get("threads") is not None:
        check_int(cfg, "threads", 1, " (or null: every core this process may use)")
    if cfg.get("logger") is not None:
        check_logger(cfg)
    if e.get("workers") is not None:
        check_int(cfg, "eval.workers", 1, " (or null: every core this process may use on the arm, one on the grid)")
    baselines = e.baselines or []
    if not isinstance(baselines, list | ListConfig):
        raise ConfigError(f"eval.baselines={baselines!r} is not allowed; give a list, e.g. eval.baselines=[expert]")
    unknown = [b for b in baselines if b not in BASELINES]
    if unknown:
        raise ConfigError(f"eval.baselines={list(baselines)} is not allowed; choose from {list(BASELINES)}")
    device = e.get("device", "auto")
    if device not in DEVICES:
        raise ConfigError(f"eval.device={device!r} is not allowed; choose one of {list(DEVICES)}")
    if device == "cuda":
        import torch  # only for an explicit GPU: the other checks run before torch loads

        if not torch.cuda.is_available():
            raise ConfigError(
                f"eval.device=cuda is not allowed here: torch sees no CUDA device (torch {torch.__version__}); "
                "use eval.device=auto or cpu, or a CUDA build of torch on a GPU machine"
            )
    for key in ("batched", "resume"):
        if not isinstance(e.get(key, False), bool):
            raise ConfigError(f"eval.{key}={e[key]!r} is not allowed; eval.{key} must be true or false")
    for key in ("failure_p", "disturb_p"):
        values = e.sweep.get(key)
        if values is None:
            continue
        if not isinstance(values, list | ListConfig) or not all(
            isinstance(v, Real) and not isinstance(v, bool) and 0 <= v < 1 for v in values
        ):
            raise ConfigError(
                f"eval.sweep.{key}={values!r} is not allowed; give a list of numbers in [0, 1), e.g. [0.0,0.2]"
            )
    if any(e.sweep.get(k) for k in ("failure_p", "disturb_p")):
        v = e.sweep.episodes
        if isinstance(v, bool) or not isinstance(v, Integral) or v < 1:
            raise ConfigError(f"eval.sweep.episodes={v!r} is not allowed; eval.sweep.episodes must be an integer >= 1")
    taken = {"lstm", *NOT_POLICY_KEYS, *baselines}
    clash = sorted(set(e.get("compare_checkpoints") or {}) & taken)
    if clash:
        raise ConfigError(f"eval.compare_checkpoints labels {clash} are taken; use other labels than {sorted(taken)}")
    for ref in [cfg.get("checkpoint"), *(e.get("compare_checkpoints") or {}).values()]:
        try:
            if ref:  # unset: load_planner says so
                local_checkpoint(ref)
        except CheckpointError as exc:
            raise ConfigError(f"checkpoint={str(ref)!r}: {exc}") from exc
    env = cfg.get("env") or {}
    if "observer" in env:  # env=robosuite
        perception = env.get("perception")
        try:
            check_observer(env.observer, OmegaConf.to_container(perception, resolve=True) if perception else None)
            filmed_episodes(OmegaConf.to_container(env.video, resolve=True) if env.get("video") else None)
        except EnvConfigError as exc:
            raise ConfigError(str(exc)) from exc
