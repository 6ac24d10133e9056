"""Start-up validation: every user-facing key is checked before any data or MLflow run exists.

Errors are `ConfigError`s whose message is one line naming the key, the value and what is allowed;
the entry points print that line and exit with status 2.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from numbers import Integral, Real
from pathlib import Path

from omegaconf import DictConfig

from src.data.encoding import ENCODERS
from src.data.generator import GENERATORS
from src.data.world import MIN_EPISODE_LEN
from src.models.networks import CELLS

EXIT_CONFIG_ERROR = 2


class ConfigError(ValueError):
    """A config value outside what is allowed; ``str()`` is the one-line message."""


def _get(cfg: DictConfig, key: str):
    node = cfg
    for part in key.split("."):
        node = node[part]
    return node


def _check_prob(cfg, key: str) -> None:
    v = _get(cfg, key)
    if v is None:
        return
    if isinstance(v, bool) or not isinstance(v, Real) or not 0.0 <= v < 1.0:
        raise ConfigError(f"{key}={v!r} is not allowed; {key} must be a number in [0, 1)")


def _check_int(cfg, key: str, minimum: int, why: str = "") -> int:
    v = _get(cfg, key)
    if isinstance(v, bool) or not isinstance(v, Integral) or v < minimum:
        raise ConfigError(f"{key}={v!r} is not allowed; {key} must be an integer >= {minimum}{why}")
    return int(v)


def validate_train_config(cfg: DictConfig) -> None:
    """Raise `ConfigError` for the first invalid key of a training config."""
    for key in ("data.failure_p", "data.pick_fail_p", "data.place_fail_p", "data.disturb_p",
                "data.long_failure_p", "data.long_disturb_p"):  # fmt: skip
        _check_prob(cfg, key)
    _check_int(cfg, "data.grid_size", 3)
    maxlen = _check_int(cfg, "data.maxlen", MIN_EPISODE_LEN, " (the shortest episode has 7 steps)")
    for key in ("data.n_train", "data.n_val", "data.n_test", "data.n_long", "data.batch_size",
                "data.eval_batch_size"):  # fmt: skip
        _check_int(cfg, key, 1)
    lo = _check_int(cfg, "data.long_min_len", maxlen + 1, " (data.maxlen + 1: long sequences never occur in training)")
    _check_int(cfg, "data.long_max_len", lo, " (data.long_min_len)")
    generator = _get(cfg, "data.generator")
    if generator not in GENERATORS:
        raise ConfigError(f"data.generator={generator!r} is not allowed; choose one of {list(GENERATORS)}")
    name = _get(cfg, "encoding.name")
    if name not in ENCODERS:
        raise ConfigError(f"encoding.name={name!r} is not allowed; choose one of {sorted(ENCODERS)}")
    cell = _get(cfg, "model.net.cell")
    if cell not in CELLS:
        raise ConfigError(f"model.net.cell={cell!r} is not allowed; choose one of {sorted(CELLS)}")
    _check_int(cfg, "model.net.hidden_size", 1)
    _check_int(cfg, "model.net.num_layers", 1)
    _check_int(cfg, "trainer.max_epochs", 1)
    _check_int(cfg, "seed", 0)


def check_group_overrides(argv: Iterable[str], conf_dir: Path) -> None:
    """Reject ``group=option`` overrides naming an option that has no file in ``conf/<group>/``.

    Hydra would fail too, but with a multi-line report; this gives the one-line error early.
    Sweep values (``a,b``) are checked one by one; Hydra's own groups (``hydra/...``) are left to it.
    """
    for arg in argv:
        if arg.startswith("-") or "=" not in arg:
            continue
        key, value = arg.split("=", 1)
        key = key.lstrip("+")
        group_dir = conf_dir / key
        if key.startswith(("hydra", "~")) or "." in key or not group_dir.is_dir():
            continue
        if "(" in value:  # sweep functions like choice(...) are expanded by Hydra
            continue
        allowed = sorted(p.stem for p in group_dir.glob("*.yaml"))
        for option in value.split(","):
            if option not in ("null", "") and option not in allowed:
                raise ConfigError(f"{key}={option!r} is not a known option; allowed: {', '.join(allowed)}")


def check_checkpoint_path(path) -> Path:
    if path is None or str(path) == "":
        raise ConfigError("checkpoint is not set; pass checkpoint=<path to a .ckpt file>")
    p = Path(os.path.expanduser(str(path)))
    if not p.is_file():
        raise ConfigError(f"checkpoint={str(path)!r} does not exist; pass the path of a .ckpt file")
    return p


def exit_on_config_error(fn, *args, **kwargs):
    """Run ``fn``; a `ConfigError` becomes its one-line message on stderr and exit status 2."""
    import sys

    try:
        return fn(*args, **kwargs)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(EXIT_CONFIG_ERROR)
