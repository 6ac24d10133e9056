"""Check every job of a Hydra sweep before any job starts, so one bad value can never leave a partial sweep."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable
from pathlib import Path

from src.config.errors import ConfigError

MULTIRUN_FLAGS = ("-m", "--multirun")
# Hydra's command-line flags that take the next argument as their value (`hydra.main`'s argument parser).
VALUE_FLAGS = ("--cfg", "-c", "--package", "-p", "--config-path", "-cp", "--config-name", "-cn", "--config-dir", "-cd")
INFO_FLAGS = ("--info", "-i")  # its value is optional: one of these
INFO_VALUES = ("all", "config", "defaults", "defaults-tree", "plugins", "searchpath")
# Hydra takes one of these modes per command, and -m is one of them.
ONE_MODE_FLAGS = ("--cfg", "-c", "--info", "-i", "--run", "-r", "--shell-completion", "-sc")


def command_overrides(argv: Iterable[str]) -> list[str]:
    """The overrides of a command line: what is left once Hydra's flags and their values are taken out."""
    out, argv = [], list(argv)
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in VALUE_FLAGS or (a in INFO_FLAGS and i + 1 < len(argv) and argv[i + 1] in INFO_VALUES):
            i += 2
            continue
        if not a.startswith("-"):
            out.append(a)
        i += 1
    return out


def is_multirun(argv: Iterable[str]) -> bool:
    """``-m``, or an option (``hparams_search=...``) whose config turns multirun on."""
    return any(a in MULTIRUN_FLAGS or a.startswith("hparams_search=") for a in argv)


def _values(override) -> list[str] | None:
    """The values a sweep override expands to, or None when they cannot be listed (an optuna interval)."""
    try:
        return list(override.sweep_string_iterator())
    except Exception:  # Hydra raises several types for sweeps that only a sampler can expand
        return None


def sweep_jobs(overrides: list[str], conf_dir: Path, config_name: str) -> list[list[str]]:
    """The overrides of every job the basic sweeper would launch: the command line's sweeps crossed with the
    config's ``hydra.sweeper.params`` (the command line wins on a key both set). Sweeps that only a sampler
    can expand (optuna's intervals) are left at their defaults."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    parsed = parser.parse_overrides(overrides)
    fixed = [o.input_line for o in parsed if not o.is_sweep_override()]
    try:
        base = _compose_with_hydra(fixed, conf_dir, config_name)
    except Exception as exc:  # Hydra raises several kinds for a config it cannot compose (a bad type, a key)
        raise ConfigError(f"the sweep's config cannot be composed: {_first_line(exc)}") from exc
    _check_launcher(base.hydra.launcher)
    _check_sweeper(base.hydra.sweeper)
    sweeps = {o.get_key_element(): o for o in parsed if o.is_sweep_override()}
    for key, value in (base.hydra.sweeper.get("params") or {}).items():
        if key not in sweeps:
            (override,) = parser.parse_overrides([f"{key}={value}"])
            sweeps[key] = override
    axes = []
    for key, override in sweeps.items():
        values = _values(override)
        if values is not None:
            axes.append([f"{key}={v}" for v in values])
    return [fixed + list(combo) for combo in itertools.product(*axes)]


def _compose_with_hydra(overrides: list[str], conf_dir: Path, config_name: str):
    """The config of ``overrides`` (no sweeps among them), Hydra's own node included."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(version_base="1.3", config_dir=str(conf_dir)):
            return compose(config_name, overrides=overrides, return_hydra_config=True)
    finally:
        GlobalHydra.instance().clear()


def _first_line(exc: BaseException) -> str:
    """The first line of ``exc``'s message, and of its cause's (where Hydra says what was wrong with a value)."""
    lines = [next((x.strip() for x in str(e).splitlines() if x.strip()), "") for e in (exc, exc.__cause__) if e]
    return ": ".join(x for x in lines if x) or type(exc).__name__


def _check_launcher(launcher) -> None:
    """A launcher's job count (joblib's and the processes launcher's ``n_jobs``) before it is built."""
    n_jobs = launcher.get("n_jobs")
    if isinstance(n_jobs, int) and not (n_jobs == -1 or n_jobs >= 1):
        raise ConfigError(
            f"hydra.launcher.n_jobs={n_jobs} is not allowed; it must be a number of jobs >= 1, or -1 (one per CPU)"
        )


def _check_sweeper(sweeper) -> None:
    """The optuna sweeper's counts, directions and storage URL, before a study is opened."""
    if not str(sweeper.get("_target_", "")).endswith("OptunaStudySweeper"):
        return
    for key in ("n_trials", "n_jobs"):
        value = sweeper.get(key)
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            raise ConfigError(f"hydra.sweeper.{key}={value} is not allowed; it must be a whole number >= 1")
    direction = sweeper.get("direction")
    directions = list(direction) if isinstance(direction, Iterable) and not isinstance(direction, str) else [direction]
    if not directions or any(d not in ("maximize", "minimize") for d in directions):
        raise ConfigError(
            f"hydra.sweeper.direction={direction} is not allowed; it must be maximize or minimize, or a list of them"
        )
    storage = sweeper.get("storage")
    if storage is None:
        return
    import sqlalchemy

    shown = storage
    try:
        url = sqlalchemy.engine.make_url(str(storage))
        shown = url.render_as_string(hide_password=True)  # the line may land in a shared log
        tables = None
        if url.get_backend_name() == "sqlite":
            url.get_dialect().import_dbapi()
            if url.database and not Path(url.database).parent.is_dir():
                raise ValueError(f"no directory {Path(url.database).parent} for the database file")
            if url.database and Path(url.database).is_file():
                with open(url.database, "rb") as f:
                    if f.read(16) != b"SQLite format 3\x00":
                        raise ValueError(f"{url.database} is a file but no SQLite database")
                tables = _table_names(sqlalchemy, url)
        else:  # a database server: reached now, before any job, with the URL's own credentials
            tables = _table_names(sqlalchemy, url)
    except Exception as exc:  # SQLAlchemy's ArgumentError, NoSuchModuleError, OperationalError; a driver's ImportError
        raise ConfigError(
            f"hydra.sweeper.storage={shown} cannot be used ({_first_line(exc)}); it must be a database URL such as "
            "sqlite:///optuna.db or postgresql+psycopg://user:password@host:5432/db, or null (in memory)"
        ) from exc

    if tables is not None and MLFLOW_TABLES <= tables and "studies" not in tables:
        raise ConfigError(
            f"hydra.sweeper.storage={shown} is not allowed: it is an MLflow tracking store, and Optuna would add its "
            "tables to it; give the study a database of its own, e.g. sqlite:///optuna.db"
        )


# Tables every MLflow tracking store has (Optuna's has "studies"): a storage that holds them is MLflow's.
MLFLOW_TABLES = frozenset({"experiments", "runs", "metrics", "params"})


def _table_names(sqlalchemy, url) -> set[str]:
    engine = sqlalchemy.create_engine(url)
    try:
        with engine.connect() as connection:
            return set(sqlalchemy.inspect(connection).get_table_names())
    finally:
        engine.dispose()


def check_sweep(argv: list[str], conf_dir: Path, config_name: str, validate: Callable) -> None:
    """Compose and ``validate`` every job; one `ConfigError` lists every bad job, and nothing has run."""
    other = [a for a in argv if a.split("=")[0] in ONE_MODE_FLAGS]
    if other and any(a in MULTIRUN_FLAGS for a in argv):
        raise ConfigError(
            f"-m cannot be combined with {other[0].split('=')[0]}: Hydra either sweeps or prints/runs one job; "
            "to see one job's config, run it without -m and with --cfg job (e.g. seed=1 instead of seed=0,1)"
        )
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    overrides = command_overrides(argv)
    jobs = sweep_jobs(overrides, conf_dir, config_name)
    bad = []
    for job in jobs:
        swept = [o for o in job if o not in overrides]
        label = " ".join(swept or job) or "(defaults)"
        try:
            GlobalHydra.instance().clear()
            with initialize_config_dir(version_base="1.3", config_dir=str(conf_dir)):
                validate(compose(config_name, overrides=job))
        except ConfigError as exc:
            bad.append(f"[{label}] {exc}")
        except Exception as exc:  # a job Hydra cannot even compose (an unknown key or option)
            bad.append(f"[{label}] {str(exc).splitlines()[0]}")
        finally:
            GlobalHydra.instance().clear()
    if bad:
        verb = "is" if len(bad) == 1 else "are"
        raise ConfigError(
            f"{len(bad)} of {len(jobs)} sweep jobs {verb} invalid, so none was started: " + "; ".join(bad)
        )
