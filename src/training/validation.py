"""Start-up checks of a training config: every user-facing key, before any data or MLflow run exists."""

from __future__ import annotations

from omegaconf import DictConfig

from src.config.checks import check_choice, check_int, check_prob, get_key
from src.config.errors import ConfigError
from src.data.encoding import ENCODERS
from src.data.generator import GENERATORS
from src.models.networks import CELLS
from src.task.world import MIN_EPISODE_LEN


def validate_train_config(cfg: DictConfig) -> None:
    """Raise `ConfigError` for the first invalid key of a training config."""
    for key in ("data.failure_p", "data.pick_fail_p", "data.place_fail_p", "data.disturb_p",
                "data.long_failure_p", "data.long_disturb_p"):  # fmt: skip
        check_prob(cfg, key)
    check_int(cfg, "data.grid_size", 3)
    maxlen = check_int(cfg, "data.maxlen", MIN_EPISODE_LEN, " (the shortest episode has 7 steps)")
    for key in ("data.n_train", "data.n_val", "data.n_test", "data.n_long", "data.batch_size",
                "data.eval_batch_size"):  # fmt: skip
        check_int(cfg, key, 1)
    lo = check_int(cfg, "data.long_min_len", maxlen + 1, " (data.maxlen + 1: long sequences never occur in training)")
    check_int(cfg, "data.long_max_len", lo, " (data.long_min_len)")
    check_choice(cfg, "data.generator", GENERATORS)
    check_choice(cfg, "encoding.name", sorted(ENCODERS))
    check_choice(cfg, "model.net.cell", sorted(CELLS))
    check_int(cfg, "model.net.hidden_size", 1)
    check_int(cfg, "model.net.num_layers", 1)
    check_int(cfg, "trainer.max_epochs", 1)
    check_int(cfg, "seed", 0)
    scheduler = get_key(cfg, "scheduler") if "scheduler" in cfg else None
    if scheduler is not None and not isinstance(scheduler, DictConfig):
        raise ConfigError(f"scheduler={scheduler!r} is not allowed; choose scheduler=none or scheduler=cosine")
