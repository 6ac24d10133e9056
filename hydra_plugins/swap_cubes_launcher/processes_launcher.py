"""``hydra/launcher=processes``: every job of a sweep in its own fresh process, ``n_jobs`` at a time.

joblib's loky pool ends every running job when one of its workers dies (``TerminatedWorkerError``), so one
``kill -9`` leaves all of them unfinished. Here a job whose process dies fails alone: the others run on, the lost
job gets a FAILED result naming its overrides and the signal, and Hydra's ``on_job_end`` callbacks get that result
in this process (the project's callback marks the job's MLflow run KILLED). A sweep that lost a job exits 1 after
its summary line (`SweepEnded`, which carries every job's result for a sweeper to record first). A SIGTERM to the sweep goes on to the running jobs, no new job starts, and the sweep exits 143.
After Ctrl-C (SIGINT, which the terminal sends to the jobs as well) no new job starts, the running ones end as
they handle it, and the sweep exits 130.
"""

# No `from __future__ import annotations`: Hydra runs this module unregistered in sys.modules, and dataclasses
# then cannot resolve string annotations.
import logging
import multiprocessing
import multiprocessing.connection
import pickle
import signal
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cloudpickle
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, configure_log, filter_overrides, run_job, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, open_dict

from src.config.cores import usable_cores
from src.config.parent import end_with_parent

log = logging.getLogger(__name__)


@dataclass
class ProcessesLauncherConf:
    _target_: str = "hydra_plugins.swap_cubes_launcher.processes_launcher.ProcessesLauncher"
    # Jobs run at once; -1: one per core this process may use (its CPU affinity).
    n_jobs: int = 2


ConfigStore.instance().store(group="hydra/launcher", name="processes", node=ProcessesLauncherConf, provider="swap")


class JobLost(RuntimeError):
    """A job whose process ended without returning a result: killed by a signal, or never started."""


class SweepEnded(SystemExit):
    """The sweep ends with ``code`` (1: it lost a job; 128 + a signal: it was stopped) after its summary line.
    ``returns`` holds every job's result, in order, the lost ones FAILED, so that a sweeper that catches it can
    record what finished before it lets the sweep end."""

    def __init__(self, code: int, returns: list[JobReturn]):
        super().__init__(code)
        self.returns = returns


@dataclass
class _Job:
    num: int
    overrides: list[str]
    swept: list[str]  # the overrides that tell this job from the sweep's others
    config: DictConfig = field(repr=False)
    process: multiprocessing.process.BaseProcess | None = field(default=None, repr=False)
    reader: multiprocessing.connection.Connection | None = field(default=None, repr=False)
    result: bytes | None = field(default=None, repr=False)
    failure: str = ""  # for the sweep's summary line

    @property
    def label(self) -> str:
        return f"#{self.num} ({' '.join(self.swept)})" if self.swept else f"#{self.num}"

    @property
    def working_dir(self) -> str:
        return str(Path(self.config.hydra.sweep.dir) / str(self.config.hydra.sweep.subdir))


def run_in_child(payload: bytes, conn: multiprocessing.connection.Connection) -> None:
    """The job's process: the state Hydra's own launchers give a job, `run_job`, and its result to the parent. It
    ends with the sweep's process, from its first line: a job killed with its sweep never opens an MLflow run."""
    end_with_parent()
    hydra_context, task_function, config, singleton_state = pickle.loads(payload)
    setup_globals()
    Singleton.set_state(singleton_state)
    HydraConfig.instance().set_config(config)
    ret = run_job(
        hydra_context=hydra_context,
        task_function=task_function,
        config=config,
        job_dir_key="hydra.sweep.dir",
        job_subdir_key="hydra.sweep.subdir",
    )
    try:
        data = cloudpickle.dumps(ret)
    except Exception as exc:  # a return value that cannot be pickled, of whatever kind
        ret.status, ret.return_value = JobStatus.FAILED, RuntimeError(f"its result cannot be pickled: {exc}")
        data = cloudpickle.dumps(ret)
    conn.send_bytes(data)
    conn.close()


def _lost(job: _Job, reason: str) -> JobReturn:
    ret = JobReturn(
        overrides=job.overrides,
        cfg=job.config,
        hydra_cfg=job.config,
        working_dir=job.working_dir,
        task_name=job.config.hydra.job.name,
        status=JobStatus.FAILED,
    )
    job.failure = f"{job.label} {reason}"
    ret.return_value = JobLost(f"job {job.failure}")
    return ret


def _exit_reason(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        return f"was killed by signal {signal.Signals(-exitcode).name}"
    if exitcode == 128 + signal.SIGTERM:  # the project's jobs close their runs as KILLED and exit 143
        return "was stopped by SIGTERM (exit status 143)"
    return f"exited with status {exitcode} without a result"


class ProcessesLauncher(Launcher):
    def __init__(self, n_jobs: int = 2) -> None:
        if not (n_jobs == -1 or n_jobs >= 1):
            raise ValueError(
                f"hydra.launcher.n_jobs={n_jobs}: must be a number of processes >= 1, or -1 (one per core)"
            )
        self.n_jobs = n_jobs if n_jobs > 0 else usable_cores()  # the cores this process may use (its affinity)
        self.config: DictConfig | None = None
        self.task_function: TaskFunction | None = None
        self.hydra_context: HydraContext | None = None
        self.stopped_by: int | None = None  # the signal that stopped the sweep

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.task_function, self.hydra_context = config, task_function, hydra_context

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        assert self.config is not None and self.hydra_context is not None
        setup_globals()
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        # Resolved before the config is sent: ${now:} is cached in the config, so every job gets this directory.
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        shared = set.intersection(*(set(o) for o in job_overrides)) if len(job_overrides) > 1 else set()
        jobs = []
        for num, overrides in enumerate(job_overrides, start=initial_job_idx):
            config = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
            with open_dict(config):
                config.hydra.job.id = f"{config.hydra.job.name}_{num}"
                config.hydra.job.num = num
            swept = [o for o in filter_overrides(overrides) if o not in shared]
            jobs.append(_Job(num, list(overrides), swept, config))
        log.info("Launching %d jobs, %d processes at a time; sweep output dir: %s", len(jobs), self.n_jobs, sweep_dir)
        for job in jobs:
            log.info("\t%s", job.label)

        results = self._run(jobs)

        failed = [job for job in jobs if results[job.num].status == JobStatus.FAILED]
        if failed:
            log.error("sweep: %d of %d jobs failed: %s", len(failed), len(jobs), "; ".join(j.failure for j in failed))
        returns = [results[job.num] for job in jobs]
        if self.stopped_by is not None:
            raise SweepEnded(128 + self.stopped_by, returns)
        if any(job.result is None for job in failed):
            # A lost job has no traceback to show: the line above is the report (Hydra's would add its own frames).
            raise SweepEnded(1, returns)
        return returns

    def _run(self, jobs: list[_Job]) -> dict[int, JobReturn]:
        """Start jobs up to n_jobs at a time and collect each one's result as its process ends."""
        ctx = multiprocessing.get_context("spawn")  # a fresh interpreter, free of this process's threads and locks
        state = Singleton.get_state()
        waiting, running, results = list(jobs), [], {}

        def stop(signum, frame):
            self.stopped_by = signum
            if signum == signal.SIGTERM:  # Ctrl-C reaches every process of the terminal's group by itself
                for job in running:
                    job.process.terminate()

        previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGTERM, signal.SIGINT)}
        try:
            while running or (waiting and self.stopped_by is None):
                while waiting and len(running) < self.n_jobs and self.stopped_by is None:
                    job = waiting.pop(0)
                    job.reader, writer = ctx.Pipe(duplex=False)
                    payload = cloudpickle.dumps((self.hydra_context, self.task_function, job.config, state))
                    job.process = ctx.Process(target=run_in_child, args=(payload, writer), name=f"job-{job.num}")
                    job.process.start()
                    writer.close()
                    running.append(job)
                # The pipe is read as soon as it is ready: a result larger than its buffer would block the child.
                ready = set(
                    multiprocessing.connection.wait(
                        [j.reader for j in running if j.reader] + [j.process.sentinel for j in running]
                    )
                )
                for job in list(running):
                    if job.reader is not None and (job.reader in ready or job.process.sentinel in ready):
                        _receive(job)
                    if job.process.sentinel in ready:
                        job.process.join()
                        running.remove(job)
                        if job.result is None:
                            results[job.num] = _lost(job, _exit_reason(job.process.exitcode))
                            # At once, here: the job's own process never got to its on_job_end.
                            self.hydra_context.callbacks.on_job_end(config=job.config, job_return=results[job.num])
                        else:
                            results[job.num] = pickle.loads(job.result)
                            if results[job.num].status == JobStatus.FAILED:
                                job.failure = f"{job.label} raised an error (its log is in {job.working_dir})"
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        for job in waiting:
            results[job.num] = _lost(job, f"was not started: the sweep got {signal.Signals(self.stopped_by).name}")
        return results


def _receive(job: _Job) -> None:
    if job.reader.poll():
        try:
            job.result = job.reader.recv_bytes()
        except (EOFError, OSError):  # its process died while sending, or sent nothing
            job.result = None
    if job.result is not None or not job.process.is_alive():
        job.reader.close()
        job.reader = None
