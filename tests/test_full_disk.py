"""A disk that fills up under a training run: one line, the run KILLED with what it wrote, and resume=true finishes
it once there is space. The disk is a small tmpfs this test mounts (it needs root, as in CI; skipped elsewhere)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from tests.helpers import REPO, mlflow_runs, train_args, train_in_process

pytestmark = pytest.mark.slow


@pytest.fixture
def small_disk(tmp_path):
    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def _grow(disk: Path) -> None:
    subprocess.run(["mount", "-o", "remount,size=64m", str(disk)], check=True)


@pytest.mark.usefixtures("seeded_store")
def test_a_full_disk_is_one_line_and_the_run_resumes_after(tmp_path, small_disk):
    args = train_args(tmp_path, "disk/run", "full-disk")
    proc = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=300)
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert proc.returncode == 1 and len(errors) == 1 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert errors[0].startswith("error: no space left on the device writing ") and "resume=true" in errors[0]
    (run,) = mlflow_runs(tmp_path, "full-disk")
    assert run.info.status == "KILLED"
    _grow(small_disk)
    metrics = train_in_process(tmp_path, "disk/again", "full-disk", "resume=true")
    (after,) = mlflow_runs(tmp_path, "full-disk")
    assert metrics["run_id"] == run.info.run_id and after.info.status == "FINISHED"
    assert (small_disk / "run" / "checkpoints" / "best.ckpt").is_file()
