"""``hydra/sweeper=optuna_study``: an Optuna search whose study lives in a storage and outlasts the sweep.

``n_trials`` is the study's size, not the number of trials one command adds: a search killed after k trials and
run again with the same storage and study name goes on to ``n_trials``, and several sweeps (on one machine or
many) can fill one study between them. Each batch of ``n_jobs`` trials goes to the launcher at once, so parallel
trials run wherever the launcher puts them (SLURM jobs included) while this process asks and tells the study.

A trial is RUNNING in the storage from ``ask`` to ``tell``; one whose sweep died (its process gone from this host)
is told FAIL by the next sweep on the study, so it neither counts toward ``n_trials`` nor stays RUNNING forever.
Trials of sweeps on other hosts, or still alive here, are left alone.

Written for optuna 5 (hydra-optuna-sweeper 1.3 requires optuna<3, whose database storage fails under the
SQLAlchemy 2 that MLflow 3 requires). The search space is Hydra's override grammar, as that plugin reads it:
``choice(...)``, ``range(...)``, ``interval(...)``, ``tag(log, interval(...))``, ``tag(int, interval(...))``.
"""

# No `from __future__ import annotations`: Hydra runs this module unregistered in sys.modules, and dataclasses
# then cannot resolve string annotations.
import logging
import math
import os
import socket
from dataclasses import dataclass
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import ChoiceSweep, IntervalSweep, Override, RangeSweep
from hydra.core.plugins import Plugins
from hydra.core.utils import JobStatus
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)

# The trial's user attribute naming the sweep that asked it: "<host>:<pid>".
SWEEP_ATTR = "sweep"


@dataclass
class OptunaStudySweeperConf:
    _target_: str = "hydra_plugins.swap_cubes_sweeper.optuna_study_sweeper.OptunaStudySweeper"
    # The sampler arrives as its config, instantiated here: a resumed study reseeds it from its seed (`_reseed`).
    _recursive_: bool = False
    # An optuna sampler, instantiated: {_target_: optuna.samplers.TPESampler, seed: 0}; null is optuna's default.
    sampler: Any = None
    # "maximize" or "minimize", or a list of them for several objectives (the job returns as many values).
    direction: Any = "maximize"
    # An RDB URL (sqlite:///optuna.db, postgresql+psycopg://user:pw@host/db); null keeps the study in memory.
    storage: str | None = None
    study_name: str | None = None
    # Trials the study is to hold, finished (COMPLETE or PRUNED), counting those of earlier sweeps.
    n_trials: int = 20
    # Trials launched at once.
    n_jobs: int = 1
    # The share of a batch's trials that may fail before the sweep stops with the first failure's error.
    max_failure_rate: float = 0.0
    # The search space: {key: "choice(1, 2)" | "range(1, 5)" | "interval(0.1, 1.0)" | "tag(log, interval(...))"}.
    params: dict[str, str] | None = None


ConfigStore.instance().store(group="hydra/sweeper", name="optuna_study", node=OptunaStudySweeperConf, provider="swap")


def distribution(override: Override):
    """The optuna distribution of one sweep override of Hydra's grammar."""
    import optuna.distributions as d

    value = override.value()
    if isinstance(value, ChoiceSweep):
        return d.CategoricalDistribution(list(value.list))
    if isinstance(value, RangeSweep):
        if all(isinstance(x, int) for x in (value.start, value.stop, value.step)) and value.step > 0:
            # Hydra's range excludes its stop, as Python's does; optuna's bounds are inclusive.
            return d.IntDistribution(value.start, value.stop - value.step, step=value.step)
        return d.CategoricalDistribution(list(override.sweep_iterator()))
    if isinstance(value, IntervalSweep):
        log_scale = "log" in value.tags
        if "int" in value.tags:
            return d.IntDistribution(int(value.start), int(value.end), log=log_scale)
        return d.FloatDistribution(value.start, value.end, log=log_scale)
    raise ValueError(
        f"{override.input_line}: an optuna search takes choice(...), range(...), interval(...) or "
        "tag(log|int, interval(...)) for a swept key"
    )


def search_space(lines: list[str]):
    """The swept keys' distributions and the fixed overrides, from ``params`` and the command line (which wins)."""
    swept, fixed = {}, {}
    for override in OverridesParser.create().parse_overrides(lines):
        key = override.get_key_element()
        swept.pop(key, None)
        fixed.pop(key, None)
        if override.is_sweep_override():
            swept[key] = distribution(override)
        else:
            fixed[key] = override.input_line
    return swept, list(fixed.values())


def _alive_here(sweep: str) -> bool:
    host, _, pid = sweep.rpartition(":")
    if host != socket.gethostname():
        return True  # another host's sweep: nothing here can tell, so it is left alone
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, ValueError):
        return True
    return True


class OptunaStudySweeper(Sweeper):
    def __init__(self, sampler, direction, storage, study_name, n_trials, n_jobs, max_failure_rate, params) -> None:
        # A sampler config (the conf's `_recursive_: false` keeps it one), or an optuna sampler object.
        self.sampler_config = sampler if isinstance(sampler, (dict, DictConfig)) else None
        self.sampler = instantiate(sampler) if self.sampler_config is not None else sampler
        self.directions = (
            list(direction) if isinstance(direction, (list, tuple)) or OmegaConf.is_list(direction) else [direction]
        )
        self.storage = storage
        self.study_name = study_name
        self.n_trials = n_trials
        self.n_jobs = n_jobs
        self.max_failure_rate = max_failure_rate
        self.params = params or {}
        self.config: DictConfig | None = None
        self.launcher = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config = config
        self.launcher = Plugins.instance().instantiate_launcher(
            config=config, hydra_context=hydra_context, task_function=task_function
        )

    def sweep(self, arguments: list[str]) -> None:
        import optuna
        from optuna.trial import TrialState
        from sqlalchemy.engine import make_url

        swept, fixed = search_space([f"{k}={v}" for k, v in self.params.items()] + list(arguments))
        study = optuna.create_study(
            study_name=self.study_name,
            storage=self.storage,
            sampler=self.sampler,
            directions=[str(d) for d in self.directions],
            load_if_exists=True,
        )
        if study.trials:  # a resumed or shared study: the seed that drew its first points would draw them again
            self._reseed(len(study.trials))
            study.sampler = self.sampler
        me = f"{socket.gethostname()}:{os.getpid()}"
        for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            owner = trial.user_attrs.get(SWEEP_ATTR, "")
            if owner and not _alive_here(owner):
                log.warning(
                    f"trial {trial.number} of study {study.study_name} was left RUNNING by a sweep that "
                    f"ended ({owner}): marked FAIL"
                )
                study.tell(trial.number, state=TrialState.FAIL)

        def to_go() -> int:
            trials = study.get_trials(deepcopy=False)
            finished = sum(t.state in (TrialState.COMPLETE, TrialState.PRUNED) for t in trials)
            running = sum(t.state == TrialState.RUNNING for t in trials)  # other sweeps' trials in flight
            return self.n_trials - finished - running

        where = make_url(self.storage).render_as_string(hide_password=True) if self.storage else "memory"
        log.info(
            f"Study {study.study_name} in {where}: {len(study.trials)} trials so far, "
            f"{max(to_go(), 0)} to go of n_trials={self.n_trials}"
        )
        launched = 0
        while (batch := min(self.n_jobs, to_go(), self.n_trials - launched)) > 0:
            trials = [study.ask(fixed_distributions=swept) for _ in range(batch)]
            for trial in trials:
                trial.set_user_attr(SWEEP_ATTR, me)
            overrides = [fixed + [f"{k}={v}" for k, v in t.params.items()] for t in trials]
            # Job numbers are the study's trial numbers, so a resumed search's jobs take their own directories.
            ended = None
            try:
                returns = self.launcher.launch(overrides, initial_job_idx=trials[0].number)
            except SystemExit as exc:  # a launcher that lost a job or was stopped: record what finished first
                returns, ended = getattr(exc, "returns", None), exc
                if returns is None:
                    raise
            launched += batch
            failed = []
            for trial, ret in zip(trials, returns, strict=True):
                values = self._values(ret)
                if values is None:
                    study.tell(trial, state=TrialState.FAIL)
                    failed.append(ret)
                else:
                    study.tell(trial, values=values)
            if ended is not None:
                self._save_results(study)
                raise ended
            if failed and len(failed) / len(returns) > self.max_failure_rate:
                for ret in failed:
                    _ = ret.return_value  # raises the job's own error, as Hydra's basic sweeper does
                raise RuntimeError(f"{len(failed)} of {len(returns)} trials returned no value to optimise")
        self._save_results(study)

    def _reseed(self, trials_so_far: int) -> None:
        """The sampler seeded anew from its seed and the study's size, so a resumed study draws new points, the same
        ones for the same seed and size; a sampler given as an object (no config) gets a fresh random seed."""
        if self.sampler_config is None or self.sampler_config.get("seed") is None:
            if self.sampler is not None:
                self.sampler.reseed_rng()
            return
        seed = (int(self.sampler_config["seed"]) * 1_000_003 + trials_so_far) % 2**32
        self.sampler = instantiate({**OmegaConf.to_container(OmegaConf.create(self.sampler_config)), "seed": seed})

    def _values(self, ret) -> list[float] | None:
        """The job's objective values, or None when it failed or returned something not one float per direction."""
        if ret.status != JobStatus.COMPLETED:
            return None
        raw = ret.return_value
        try:
            values = [float(v) for v in (raw if isinstance(raw, (list, tuple)) else [raw])]
        except (TypeError, ValueError):
            log.warning(f"trial returned {raw!r}: not a number to optimise")
            return None
        if len(values) != len(self.directions) or not all(math.isfinite(v) for v in values):
            log.warning(f"trial returned {raw!r}: {len(self.directions)} finite value(s) wanted")
            return None
        return values

    def _save_results(self, study) -> None:
        from optuna.trial import TrialState

        finished = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        results: dict[str, Any] = {"name": "optuna", "study_name": study.study_name, "n_trials": len(finished)}
        if not finished:
            log.warning("the study holds no finished trial")
        elif len(self.directions) == 1:
            best = study.best_trial
            results.update(best_params=best.params, best_value=best.value, best_trial=best.number)
            log.info(f"Best trial {best.number}: {best.value} with {best.params}")
        else:
            results["solutions"] = [{"params": t.params, "values": t.values} for t in study.best_trials]
        OmegaConf.save(OmegaConf.create(results), f"{self.config.hydra.sweep.dir}/optimization_results.yaml")
