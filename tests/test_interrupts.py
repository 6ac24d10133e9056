"""Interrupts and crashes: SIGTERM closes a run KILLED and exits 143, a crash closes it FAILED with its traceback,
a SIGTERM that NumPy swallows still stops the loops, and a spawned training process ends with its parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from tests.helpers import (
    EPOCH_SLEEP,
    FAULT,
    REPO,
    mlflow_runs,
    train_args,
    train_in_process,
    wait_for_checkpoint,
    wait_until,
)


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_sigterm_marks_the_run_killed_and_leaves_a_usable_checkpoint(tmp_path):
    from src.policies.lstm import Planner

    proc = subprocess.Popen(
        train_args(tmp_path, "run", "t", "trainer.max_epochs=50"),
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    wait_for_checkpoint(proc, last, min_epoch=0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    (run,) = mlflow_runs(tmp_path, "t")
    assert run.info.status == "KILLED", err[-2000:]
    Planner.from_checkpoint(last).act({"cube_a": (0, 0), "cube_b": (1, 1), "gripper_full": False, "temp": (2, 2)})


@pytest.mark.usefixtures("seeded_store")
def test_a_crash_closes_the_run_failed_with_its_traceback(tmp_path):
    with pytest.raises(ValueError, match="Invalid beta parameter"):
        train_in_process(tmp_path, "run", "c", "+model.optimizer.betas=[2.0,0.9]", "trainer.max_epochs=1")
    (run,) = mlflow_runs(tmp_path, "c")
    assert run.info.status == "FAILED"
    client = MlflowClient(f"sqlite:///{tmp_path}/mlruns/mlflow.db")
    text = Path(client.download_artifacts(run.info.run_id, "traceback.txt", str(tmp_path))).read_text()
    assert "Invalid beta parameter" in text


def test_a_sigterm_whose_raise_numpy_clears_still_stops_at_the_next_check():
    """SigtermInterrupts' handler raises at the next bytecode, which can be Python code that NumPy calls while it
    looks up an operand's special methods; NumPy clears whatever error that lookup raised, so the raise is lost (an
    `evaluate.py` ran all its 1,000 LSTM episodes after a SIGTERM so). The loops' `check` stops there instead."""
    import numpy as np

    from src.tracking.runs import SigtermInterrupts

    class SignalsInLookup(type):
        def __getattr__(cls, name):  # NumPy asks the operand's type for __array_ufunc__ and the like
            os.kill(os.getpid(), signal.SIGTERM)  # handled before os.kill returns: the handler raises here
            raise AttributeError(name)

    class Operand(metaclass=SignalsInLookup):
        pass

    with SigtermInterrupts() as sigterm:
        np.zeros(3) == Operand()  # noqa: B015 -- returns: the KeyboardInterrupt raised in the lookup was cleared
        assert sigterm.received
        with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
            sigterm.check()
    with SigtermInterrupts() as quiet:
        quiet.check()  # no SIGTERM, no interrupt


PARENT_SCRIPT = """
import multiprocessing, os, sys, time
sys.path.insert(0, sys.argv[2])


def child(path):
    from src.callbacks.lifecycle import EndWithParentProcess

    EndWithParentProcess().setup(None, None, "fit")
    with open(path, "w") as f:
        f.write(str(os.getpid()))
    time.sleep(300)


if __name__ == "__main__":
    p = multiprocessing.get_context("spawn").Process(target=child, args=(sys.argv[1],))
    p.start()
    p.join()
"""


@pytest.mark.slow
def test_a_spawned_training_process_ends_when_its_parent_is_killed(tmp_path):
    """What a ddp_spawn worker or a processes-launcher job does when train.py or the sweep gets kill -9."""
    import psutil

    script, pid_file = tmp_path / "parent.py", tmp_path / "child.pid"
    script.write_text(PARENT_SCRIPT)
    parent = subprocess.Popen([sys.executable, str(script), str(pid_file), str(REPO)])
    wait_until(lambda: pid_file.exists() and pid_file.read_text(), parent, "the child's start", timeout=120)
    child = psutil.Process(int(pid_file.read_text()))
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 30

    def gone() -> bool:  # ended: reaped, or a zombie where no init reaps orphans (some containers)
        try:
            return child.status() == psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return True

    while not gone():
        if time.monotonic() > deadline:
            child.kill()
            raise AssertionError("the child went on running after its parent was killed")
        time.sleep(0.1)


@pytest.mark.slow
@pytest.mark.usefixtures("seeded_store")
def test_a_killed_ddp_worker_is_one_line_and_a_killed_run(tmp_path):
    """trainer=ddp_cpu trainer.devices=2, one worker killed with SIGKILL mid-fit: train.py ends with one line naming
    the process and the signal, exit 1, and the run is KILLED (resume=true continues it), not FAILED."""
    import psutil

    args = train_args(tmp_path, "ddp", "ddp-kill", FAULT, "trainer=ddp_cpu", "trainer.devices=2")
    proc = subprocess.Popen(args, cwd=REPO, env={**os.environ, EPOCH_SLEEP: "5"}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    train = psutil.Process(proc.pid)

    def workers() -> list:
        found = []
        for child in train.children():
            try:
                if "spawn_main" in " ".join(child.cmdline()):  # not multiprocessing's resource tracker
                    found.append(child)
            except psutil.Error:  # ended meanwhile
                continue
        return found

    wait_until(lambda: (tmp_path / "ddp" / "checkpoints" / "last.ckpt").exists() and len(workers()) >= 2, proc,
               "an epoch of two workers", 300)  # fmt: skip
    sorted(workers(), key=lambda c: c.create_time())[-1].kill()
    _, stderr = proc.communicate(timeout=120)
    errors = [line for line in stderr.splitlines() if line.startswith("error: ")]
    assert proc.returncode == 1 and len(errors) == 1, stderr[-3000:]
    assert "was killed by signal SIGKILL; the run is KILLED" in errors[0] and "Traceback" not in stderr
    (run,) = mlflow_runs(tmp_path, "ddp-kill")
    assert run.info.status == "KILLED"
