"""Generic checks of config values, each raising a one-line `ConfigError` naming the key and what is allowed.

The project-specific validation (which keys, which choices) lives beside the code that reads them:
`src.training.checks` and `src.evaluation.checks`.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable
from numbers import Integral, Real
from pathlib import Path

from src.config.errors import ConfigError


def get_key(cfg, key: str):
    """``cfg["a"]["b"]`` for ``key="a.b"``."""
    node = cfg
    for part in key.split("."):
        node = node[part]
    return node


def check_prob(cfg, key: str) -> None:
    """A probability in [0, 1), or null."""
    v = get_key(cfg, key)
    if v is None:
        return
    if isinstance(v, bool) or not isinstance(v, Real) or not 0.0 <= v < 1.0:
        raise ConfigError(f"{key}={v!r} is not allowed; {key} must be a number in [0, 1)")


def check_int(cfg, key: str, minimum: int, why: str = "") -> int:
    v = get_key(cfg, key)
    if isinstance(v, bool) or not isinstance(v, Integral) or v < minimum:
        raise ConfigError(f"{key}={v!r} is not allowed; {key} must be an integer >= {minimum}{why}")
    return int(v)


def check_failure_shape(cfg, prefix: str) -> None:
    """The widened failure model's keys under ``prefix`` (``data``, ``eval.failures``) that are present and not
    null: probabilities in [0, 1), a misplace radius >= 1, flags true or false."""
    node = get_key(cfg, prefix)
    for key in ("carry_drop_p", "finish_fail_p", "disturb_goal_p"):
        if key in node:
            check_prob(cfg, f"{prefix}.{key}")
    if node.get("misplace_radius") is not None:
        check_int(cfg, f"{prefix}.misplace_radius", 1, " (1: the 8 neighbours of the target)")
    for key in ("misplace_onto_special", "misplace_same_cell"):
        if node.get(key) is not None:
            check_choice(cfg, f"{prefix}.{key}", [False, True])


def check_choice(cfg, key: str, allowed: Iterable) -> None:
    v = get_key(cfg, key)
    allowed = list(allowed)
    # Of the same type too: 1 == True in Python, but encoding.failure_signal=1 is not one of [False, True].
    if not any(v == a and type(v) is type(a) for a in allowed):
        raise ConfigError(f"{key}={v!r} is not allowed; choose one of {allowed}")


def check_group_overrides(argv: Iterable[str], conf_dir: Path) -> None:
    """Reject ``group=option`` overrides naming an option that has no file in ``conf/<group>/``.

    Hydra would fail too, but with a multi-line report; this gives the one-line error early. A ``hydra.run.dir`` or
    ``hydra.sweep.dir`` given here must be a directory this process can make and write.
    Sweep values (``a,b``) are checked one by one; Hydra's own groups (``hydra/launcher``, ``hydra/sweeper``, ...)
    against the options Hydra and its plugins offer.
    """
    for arg in argv:
        if arg.startswith("~hydra/"):  # deleting one of Hydra's groups (no "=" needed)
            _check_hydra_group(*arg.partition("=")[::2], conf_dir)
        if arg.startswith("-") or "=" not in arg:
            continue
        key, value = arg.split("=", 1)
        key = key.lstrip("+")
        if key in ("hydra.run.dir", "hydra.sweep.dir") and "${" not in value:  # Hydra makes it before any check
            check_writable_dir(key, value)
            continue
        if key.lstrip("~").startswith("hydra/") and "(" not in value:
            _check_hydra_group(key, value, conf_dir)
            continue
        group_dir = conf_dir / key
        if key.startswith(("hydra", "~")) or "." in key or not group_dir.is_dir():
            continue
        if "(" in value:  # sweep functions like choice(...) are expanded by Hydra
            continue
        _check_options(key, value, sorted(p.stem for p in group_dir.glob("*.yaml")))


def _check_hydra_group(key: str, value: str, conf_dir: Path) -> None:
    """One of Hydra's own groups (``hydra/launcher``, ``hydra/sweeper``, ...): one option it offers, never none."""
    group = key.lstrip("~")
    allowed = _hydra_group_options(conf_dir, group)
    if key.startswith("~") or value in ("null", ""):
        given = f"{key}={value}" if value else key
        raise ConfigError(f"{given} is not allowed; {group} needs an option: one of {', '.join(allowed)}")
    if "," in value:
        raise ConfigError(f"{key}={value} is not allowed; Hydra cannot sweep its own groups: name one option")
    _check_options(key, value, allowed)


def _check_options(key: str, value: str, allowed: list[str]) -> None:
    for option in value.split(","):
        if option not in ("null", "") and option not in allowed:
            raise ConfigError(f"{key}={option!r} is not a known option; allowed: {', '.join(allowed)}")


def _hydra_group_options(conf_dir: Path, group: str) -> list[str]:
    """The options of one of Hydra's own config groups: its own, its plugins' and ``conf/<group>/``."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(version_base="1.3", config_dir=str(conf_dir)):
            return sorted(GlobalHydra.instance().config_loader().get_group_options(group))
    finally:
        GlobalHydra.instance().clear()


def check_writable_dir(key: str, path) -> None:
    """``path`` is, or can be created as, a directory this process may write to."""
    p = Path(os.path.expanduser(str(path))).absolute()
    existing = p
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if existing.exists() and not existing.is_dir():
        raise ConfigError(f"{key}={str(path)!r} is not allowed; {existing} is a file, not a directory")
    try:  # a real write, not os.access: root passes access() checks on directories it still cannot write
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        raise ConfigError(f"{key}={str(path)!r} is not allowed; {existing} is not writable ({exc.strerror})") from exc


# Schemes MLflow's tracking client serves (a file:// store is refused by MLflow 3.18).
TRACKING_SCHEMES = ("sqlite", "http", "https", "postgresql", "mysql", "mssql", "databricks")


def check_logger(cfg) -> None:
    """``logger.*`` as both entry points use it: a tracking URI MLflow serves and a non-empty experiment name."""
    check_tracking_uri(str(cfg.logger.tracking_uri))
    artifacts = cfg.logger.get("artifact_location")
    if artifacts and "://" not in str(artifacts) and str(cfg.logger.tracking_uri).startswith("sqlite:"):
        check_writable_dir("logger.artifact_location", artifacts)  # a local store's artifacts, written by this process
    name = cfg.logger.get("experiment_name")
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(f"logger.experiment_name={name!r} is not allowed; it must be a non-empty name")


def check_tracking_uri(uri: str, key: str = "logger.tracking_uri") -> None:
    """A scheme MLflow serves, and for sqlite a database whose directory this process can write."""
    scheme = uri.split(":", 1)[0].split("+", 1)[0] if ":" in uri else ""
    if scheme not in TRACKING_SCHEMES:
        raise ConfigError(
            f"{key}={uri!r} is not allowed; use sqlite:///<path>.db or http(s)://<server> "
            f"(schemes: {', '.join(TRACKING_SCHEMES)})"
        )
    if scheme == "sqlite":
        if not uri.startswith("sqlite:///"):
            raise ConfigError(f"{key}={uri!r} is not allowed; a sqlite store is sqlite:///<path>.db")
        try:
            check_writable_dir(key, Path(uri.removeprefix("sqlite:///")).parent)
        except ConfigError as exc:
            raise ConfigError(f"{key}={uri!r} is not allowed; {str(exc).split('; ', 1)[-1]}") from exc
