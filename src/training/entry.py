"""What an entry point (``train.py``, ``train_perception.py``) runs for one job: the checks before anything loads,
SLURM's requeue, the resume target, and a tracking server that stops answering, around `run_training`."""

from __future__ import annotations

from omegaconf import DictConfig, open_dict

from src.training.recipes import Recipe


def train(cfg: DictConfig, recipe: Recipe) -> dict[str, float]:
    """Check, then train ``recipe``'s model; return the final metrics.

    Raises `ConfigError` before anything is generated or tracked if a value is invalid.
    """
    from src.training.resume import requeued_checkpoint, resume_target

    # Before Lightning loads (seconds): a bad value, or a ckpt_path / resume=true that cannot be continued,
    # fails at once. run_training repeats both (read-only) checks.
    recipe.validate(cfg)
    requeued = requeued_checkpoint(cfg)
    if requeued is not None:  # SLURM runs this job again: it goes on from its own last checkpoint
        with open_dict(cfg):
            cfg.ckpt_path = str(requeued)
    resume_target(cfg, recipe.check_checkpoint)
    from src.tracking.store import bound_http_retries, server_unavailable
    from src.training.run import run_training

    tracking_uri = cfg.logger.tracking_uri if cfg.get("logger") else None
    bound_http_retries(tracking_uri)
    try:
        return run_training(cfg, recipe)
    except Exception as exc:
        gone = server_unavailable(exc, tracking_uri)
        if gone is None:
            raise
        raise gone from exc


def run_job(cfg: DictConfig, recipe: Recipe) -> dict[str, float]:
    """`train` as a command runs it: a user's bad value is one line and exit status 2, a tracking server that
    stopped answering one line and exit status 1 (not the user's mistake)."""
    import sys

    from src.config.errors import exit_on_config_error
    from src.tracking.store import TrackingServerUnavailable

    try:
        return exit_on_config_error(train, cfg, recipe)
    except TrackingServerUnavailable as err:  # nothing to add to the line
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
