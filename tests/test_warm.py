"""The tests' warm start (tests/warm.py) gives a command the process a cold start gives it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from tests import warm

pytestmark = pytest.mark.slow  # real processes

# Named like an entry point, so that the warm start takes it. It reports what a script can see of how it was started.
PROBE = """
import atexit, gc, json, os, signal, sys, time
atexit.register(lambda: open(os.environ["PROBE_ATEXIT"], "w").write("ran"))
def typed(x: int): ...
print(json.dumps({"argv": sys.argv, "file": __file__, "name": __name__, "spec": repr(__spec__), "path0": sys.path[0],
                  "cwd": os.getcwd(), "probe": os.environ.get("PROBE"), "gone": "PROBE_GONE" in os.environ,
                  "umask": oct(os.umask(0o22)), "annotation": repr(typed.__annotations__["x"]),
                  "fds": sorted(os.listdir("/proc/self/fd")), "session": os.getsid(0) == os.getpid(),
                  "signals": {s.name: str(signal.getsignal(s)) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD,
                                                                          signal.SIGPIPE, signal.SIGHUP)},
                  "omp": os.environ.get("OMP_NUM_THREADS"), "torch_loaded": "torch" in sys.modules,
                  "gc_enabled": gc.isenabled(), "gc_frozen": gc.get_freeze_count(),
                  "aten": "torch" in sys.modules and sys.modules["torch"].backends.cpu.get_cpu_capability()}), flush=True)
print("to stderr", file=sys.stderr, flush=True)
mode = sys.argv[1]
if mode == "raise":
    raise RuntimeError("boom")
if mode == "exit2":
    sys.exit(2)
if mode == "sleep":
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    time.sleep(60)
"""


@pytest.fixture(autouse=True)
def warm_start_on(monkeypatch):
    """These tests are of the warm start itself: on even where the suite runs every other command cold."""
    monkeypatch.delenv("SWAP_TEST_COLD", raising=False)


@pytest.fixture
def probe(tmp_path):
    folder = tmp_path / "app"
    folder.mkdir()
    (folder / "train.py").write_text(PROBE)
    return folder


def _env(tmp_path, **extra):
    env = {k: v for k, v in os.environ.items() if k != "PROBE_GONE"}
    return {**env, "PROBE": "yes", "PROBE_ATEXIT": str(tmp_path / "atexit"), **extra}


def test_a_command_sees_the_same_start_and_ends_the_same_way_warm_or_cold(probe, tmp_path):
    os.environ["PROBE_GONE"] = "1"  # in the server's environment if it starts now; not in the command's
    old_umask = os.umask(0o027)  # the caller's, which the command takes
    try:
        seen = {}
        for cold in (False, True):
            done = warm.run([sys.executable, "train.py", "ok"], cwd=probe, env=_env(tmp_path), capture_output=True,
                            text=True, timeout=120, cold=cold)  # fmt: skip
            assert done.returncode == 0, done.stderr
            assert done.stderr == "to stderr\n"
            assert (tmp_path / "atexit").read_text() == "ran", "the interpreter's normal exit ran the atexit handlers"
            (tmp_path / "atexit").unlink()
            seen[cold] = json.loads(done.stdout)
    finally:
        del os.environ["PROBE_GONE"]
        os.umask(old_umask)
    assert seen[False].pop("torch_loaded") and not seen[True].pop("torch_loaded"), "one warm start, one cold"
    assert seen[False].pop("aten") and seen[True].pop("aten") is False  # what torch chose: only where it is loaded
    # Warm, the preloaded libraries are frozen out of the collector's reach; it runs in both (`gc_enabled`).
    assert seen[False].pop("gc_frozen") > 100_000 and seen[True].pop("gc_frozen") == 0
    assert seen[False] == seen[True]
    assert {k: seen[True][k] for k in ("argv", "file", "name", "spec", "path0", "cwd", "probe", "gone", "umask")} == {
        "argv": ["train.py", "ok"], "file": str(probe / "train.py"), "name": "__main__", "spec": "None",
        "path0": str(probe), "cwd": str(probe), "probe": "yes", "gone": False, "umask": "0o27"}  # fmt: skip
    assert seen[True]["annotation"] == "<class 'int'>" and seen[True]["fds"] == ["0", "1", "2", "3"]
    assert seen[True]["gc_enabled"] is True

    for cold in (False, True):
        raised = warm.run([sys.executable, "train.py", "raise"], cwd=probe, env=_env(tmp_path), capture_output=True,
                          text=True, timeout=120, cold=cold)  # fmt: skip
        assert raised.returncode == 1 and raised.stderr.rstrip().endswith("RuntimeError: boom")
        assert warm.run([sys.executable, "train.py", "exit2"], cwd=probe, env=_env(tmp_path), cold=cold,
                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode == 2  # fmt: skip
        missing = warm.run([sys.executable, "nowhere/train.py"], cwd=probe, env=_env(tmp_path), capture_output=True,
                           text=True, cold=cold)  # fmt: skip
        assert missing.returncode == 2 and "can't open file" in missing.stderr


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGKILL, -signal.SIGKILL)])
def test_a_warm_command_is_a_process_of_its_own_for_signals(probe, tmp_path, sig, code):
    proc = warm.Popen([sys.executable, "train.py", "sleep"], cwd=probe, env=_env(tmp_path), stdout=subprocess.PIPE,
                      stderr=subprocess.STDOUT, text=True)  # fmt: skip
    assert isinstance(proc, warm.WarmProcess)
    assert json.loads(proc.stdout.readline())["torch_loaded"]
    assert proc.stdout.readline() == "to stderr\n", "stderr=STDOUT merges the streams"
    assert proc.poll() is None
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(timeout=0.2)
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == code and out == ""
    proc.kill()  # as Popen's: nothing once it has ended
    assert proc.poll() == code


def _neither_has(key: str, *candidates: str) -> str:
    """A value of ``key`` that neither this worker nor its server has (the suite may run under
    ATEN_CPU_CAPABILITY=default, a user's shell may set OMP_NUM_THREADS=1)."""
    return next(v for v in candidates if v not in (os.environ.get(key), warm.SERVER.env.get(key)))


def test_only_a_command_given_other_load_time_settings_starts_cold(probe, tmp_path):
    assert warm.SERVER.ensure()
    before, omp = os.environ.get("OMP_NUM_THREADS"), _neither_has("OMP_NUM_THREADS", "3", "5")
    os.environ["OMP_NUM_THREADS"] = omp  # set in the worker after the server started, as cv2 sets LD_LIBRARY_PATH
    try:
        proc = warm.Popen([sys.executable, "train.py", "ok"], cwd=probe, env=_env(tmp_path), stdout=subprocess.PIPE,
                          text=True)  # fmt: skip
        out, _ = proc.communicate(timeout=120)
    finally:
        if before is None:
            del os.environ["OMP_NUM_THREADS"]
        else:
            os.environ["OMP_NUM_THREADS"] = before
    assert isinstance(proc, warm.WarmProcess) and json.loads(out)["omp"] == omp, "warm, with the worker's setting"
    for extra in (
        {"ATEN_CPU_CAPABILITY": _neither_has("ATEN_CPU_CAPABILITY", "default", "avx2")},
        {"PYTHONHASHSEED": _neither_has("PYTHONHASHSEED", "7", "8")},
        {"OMP_NUM_THREADS": _neither_has("OMP_NUM_THREADS", "1", "2")},
    ):
        assert all(os.environ.get(k) != v and warm.SERVER.env.get(k) != v for k, v in extra.items()), extra
        proc = warm.Popen([sys.executable, "train.py", "ok"], cwd=probe, env=_env(tmp_path, **extra),
                          stdout=subprocess.PIPE, text=True)  # fmt: skip
        out, _ = proc.communicate(timeout=120)
        assert isinstance(proc, subprocess.Popen) and not json.loads(out)["torch_loaded"], extra


def test_a_command_asking_for_its_own_settings_is_forked_from_a_server_started_with_them(probe, tmp_path):
    """own_settings=True (the golden runs under other kernels): commands given the same load-time setting share a
    warm server of that setting, whose torch chose its kernels under it, as a cold start's does."""
    aten = _neither_has("ATEN_CPU_CAPABILITY", "default", "avx2")
    env = _env(tmp_path, ATEN_CPU_CAPABILITY=aten)
    procs = [warm.Popen([sys.executable, "train.py", "ok"], cwd=probe, env=env, stdout=subprocess.PIPE, text=True,
                        own_settings=True) for _ in range(2)]  # fmt: skip
    seen = [json.loads(p.communicate(timeout=120)[0]) for p in procs]
    assert all(isinstance(p, warm.WarmProcess) and p.returncode == 0 for p in procs)
    if aten == "default":
        chosen = "DEFAULT"  # ATen's portable kernels, on any processor
    else:  # the suite runs under "default" itself: what a cold start under "avx2" chooses on this processor
        ask = "import torch; print(torch.backends.cpu.get_cpu_capability())"
        chosen = subprocess.run([sys.executable, "-c", ask], env=env, capture_output=True, text=True, check=True)
        chosen = chosen.stdout.strip()
    assert [s["aten"] for s in seen] == [chosen] * 2
    server = warm.SETTINGS_SERVERS[(("ATEN_CPU_CAPABILITY", aten),)]  # shared with the golden runs of that setting
    assert server.pid not in (None, warm.SERVER.pid) and server.env["ATEN_CPU_CAPABILITY"] == aten


def test_the_server_leaves_with_the_process_that_started_it():
    """A test worker that exits stops its server (atexit); one that is killed, as here, leaves the server to notice
    within a second or so."""
    code = "import time; from tests import warm; warm.SERVER.ensure(); print(warm.SERVER.pid, warm.SERVER.path, flush=True); time.sleep(60)"
    starter = subprocess.Popen([sys.executable, "-c", code], cwd=warm.REPO, stdout=subprocess.PIPE, text=True)
    pid, socket_path = starter.stdout.readline().split()
    server = psutil.Process(int(pid))
    starter.kill()
    starter.wait(timeout=120)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        if not server.is_running() or server.status() == psutil.STATUS_ZOMBIE:
            assert not Path(socket_path).parent.exists(), "the server left its socket's folder behind"
            return
        time.sleep(0.1)
    raise AssertionError("the warm server outlived the killed process that started it")


def test_the_test_workers_collector_runs_with_what_the_collection_loaded_frozen():
    """conftest.py keeps the collector off while the collection imports the libraries, then freezes what they made
    and turns it back on before the first test: on, with those objects out of its reach, in every test."""
    import gc

    assert gc.isenabled() and gc.get_freeze_count() > 0
