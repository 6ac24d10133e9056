"""Start the entry points the tests run (``python train.py ...``) from a warm interpreter (docs/testing.md).

A ``train.py`` process spends 9-12 s of CPU here importing torch, Lightning and MLflow before its first line, and
the suite starts about a hundred of them. Here one server process per test worker imports those libraries once, then
forks a child for each command. The child is a process of its own: its pid, signals, exit status, streams, working
directory, session and environment are the command's. It runs the script as ``python script.py args`` does (argv,
``sys.path[0]``, a fresh ``__main__``) and ends through the interpreter's normal exit, atexit handlers included.
PyTorch's DataLoader forks its workers from an interpreter with the same libraries loaded in the same way.

What differs from a cold start:
- the libraries were loaded under the server's environment, so a command given an environment of its own that
  differs from the server's in a variable read at load time (``AT_LOAD``: the interpreter's ``PYTHON*``, the CPU
  kernels', the thread pools') starts cold; or, where its caller asks (``own_settings=True``: settings that many
  commands share, such as the golden runs under ATen's portable kernels), is forked from a second server started
  with those settings, one per setting and test worker. What libraries loaded in the test worker set in its
  environment while the tests run (cv2 adds to ``LD_LIBRARY_PATH``) reaches the command's environment as it would a
  cold one's, but does not make it cold: a user's shell has none of it;
- the children of one server share its hash seed;
- the libraries' objects are frozen out of the garbage collector's reach (`gc.freeze`), which a cold start's
  collections walk again and again; the collector itself runs, as in a cold start;
- what a process does before those imports is not exercised. The tests of that (a bad value refused before the
  libraries load) call `subprocess` directly, and ``SWAP_TEST_COLD=1`` starts every command cold.
The golden test's bit-for-bit records, made by cold starts, are met by warm ones (tests/golden/record.py).
"""

from __future__ import annotations

import atexit
import builtins
import contextlib
import gc
import importlib
import importlib.machinery
import json
import logging
import os
import selectors
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import types
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# What the entry points import before their first line of work.
PRELOAD = (
    "torch",
    "lightning",
    "mlflow",
    "mlflow.pyfunc",
    "mlflow.store.tracking.sqlalchemy_store",
    "hydra",
    "omegaconf",
)
SCRIPTS = {"train.py", "evaluate.py", "train_perception.py"}
# Environment variables that the interpreter or the preloaded libraries read when they start or load.
AT_LOAD_PREFIXES = ("PYTHON", "ATEN_", "ONEDNN_", "DNNL_", "OMP_", "MKL_", "KMP_", "OPENBLAS_", "TORCH_", "PYTORCH_")
AT_LOAD = {"LD_PRELOAD", "LD_LIBRARY_PATH", "MLFLOW_LOGGING_LEVEL", "MLFLOW_CONFIGURE_LOGGING"}


def freeze_loaded() -> None:
    """Take what is loaded now out of the garbage collector's reach and turn the collector on (it was off while they
    loaded): its full collections walked those long-lived objects again and again, and in a forked child copied
    their pages (docs/testing.md, fifteenth round). Used by this server and by each test worker (conftest.py)."""
    gc.collect()
    gc.freeze()
    gc.enable()


def read_at_load(key: str) -> bool:
    return key in AT_LOAD or key.startswith(AT_LOAD_PREFIXES)


def differs_at_load(env: dict[str, str], server: Server | None = None) -> list[str]:
    """The load-time variables that a command's environment sets apart from both the test worker's own (what the
    test asked for) and the server's (the worker's own server by default)."""
    server_env = (server or SERVER).env
    keys = {k for k in (*env, *os.environ, *server_env) if read_at_load(k)}
    return sorted(k for k in keys if env.get(k) != os.environ.get(k) and env.get(k) != server_env.get(k))


# ---- the server ------------------------------------------------------------------------------------------------


def _recv_request(conn: socket.socket) -> tuple[dict, list[int]]:
    data, fds, _, _ = socket.recv_fds(conn, 1 << 20, 3)
    while not data.endswith(b"\n"):
        more = conn.recv(1 << 20)
        if not more:
            raise ConnectionError("request cut short")
        data += more
    return json.loads(data), fds


def _map_installed_packages() -> None:
    """Do once here what every train.py child does when it logs its model: the first model a process saves, MLflow
    maps the installed packages to check the model's requirements against them (0.36 s of CPU here: docs/testing.md,
    twelfth round). Through the public API, with a throwaway model and nothing shown; the children inherit the
    map. The installed packages do not change while the suite runs. Only a saving: if it fails, each child makes its
    own map."""
    import mlflow.pyfunc

    class Echo(mlflow.pyfunc.PythonModel):
        def predict(self, context, model_input: list[str], params: dict | None = None) -> list[str]:
            return model_input

    mlflow_log = logging.getLogger("mlflow")
    level = mlflow_log.level
    mlflow_log.setLevel(logging.ERROR)
    try:
        with tempfile.TemporaryDirectory() as d, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mlflow.pyfunc.save_model(os.path.join(d, "model"), python_model=Echo(), pip_requirements=[])
    except Exception as exc:
        print(
            f"warm server: MLflow's package map not made ahead ({exc!r}); each command makes its own", file=sys.stderr
        )
    finally:
        mlflow_log.setLevel(level)


def _serve(path: str) -> tuple[dict, list[int], list]:
    """Preload, then fork a child per request; returns only in a child, with its request and stream fds."""
    # Lightning gives its logger a handler of its own when it loads before the root logger has one. An entry point
    # loads it after Hydra set up logging, so this stands in for Hydra's handlers until the child's Hydra replaces it.
    logging.getLogger().addHandler(logging.NullHandler())
    gc.disable()  # the preload's objects live as long as the server: no collection walks them while they load
    # What the imports show under the filters in force (none today) is each command's to show, as a cold start's
    # imports would: recorded here, shown again in every child.
    with warnings.catch_warnings(record=True) as shown:
        for name in PRELOAD:
            importlib.import_module(name)
    _map_installed_packages()
    freeze_loaded()  # here and so in every child
    sys.modules.setdefault("tests.warm", sys.modules[__name__])  # how bench.suite_cpu's hook tells a forked child
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    listener.listen(64)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # a handler, so that the wakeup fd hears of exits
    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ)
    sel.register(wake_r, selectors.EVENT_READ)
    children: dict[int, socket.socket] = {}
    parent = os.getppid()
    print("ready", flush=True)
    while True:
        if os.getppid() != parent:  # the test worker is gone: so is this server (its children finish on their own)
            shutil.rmtree(os.path.dirname(path), ignore_errors=True)
            sys.exit(0)
        for key, _ in sel.select(timeout=1.0):
            if key.fileobj is listener:
                try:
                    conn, _ = listener.accept()
                except OSError:  # out of fds, say: that client's connect fails and it starts cold
                    continue
                fds: list[int] = []
                try:
                    request, fds = _recv_request(conn)
                    if len(fds) != 3:
                        raise ValueError(f"{len(fds)} stream fds, not 3")
                    sys.stdout.flush()
                    sys.stderr.flush()
                    pid = os.fork()
                except (ConnectionError, ValueError, OSError) as exc:  # the client starts that command cold
                    with contextlib.suppress(OSError):
                        conn.sendall(f"error {exc!r}\n".encode())
                    conn.close()
                    for fd in fds:
                        os.close(fd)
                    continue
                if pid == 0:
                    signal.set_wakeup_fd(-1)
                    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
                    sel.close()
                    for fd in (wake_r, wake_w):
                        os.close(fd)
                    listener.close()
                    for other in children.values():
                        other.close()
                    conn.close()
                    return request, fds, shown
                for fd in fds:
                    os.close(fd)
                try:
                    conn.sendall(f"{pid}\n".encode())
                except OSError:
                    pass
                children[pid] = conn
            else:
                os.read(wake_r, 4096)  # a SIGCHLD's wakeup byte: the exits are collected below
        while children:
            pid, status = os.waitpid(-1, os.WNOHANG)
            if pid == 0:
                break
            conn = children.pop(pid, None)
            if conn is not None:
                try:
                    conn.sendall(f"{status}\n".encode())
                except OSError:
                    pass
                conn.close()


def _become(request: dict, fds: list[int], shown: list) -> None:
    """In the forked child: take the command's streams, session, umask, directory, environment and argv, and run
    it."""
    if request["new_session"]:
        os.setsid()
    for target, fd in enumerate(fds):
        os.dup2(fd, target)
        os.close(fd)
    os.umask(request["umask"])
    for w in shown:
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    # As `python script.py` runs it: argv[0] as given, the script's folder first on the path, an absolute
    # __file__, and a fresh __main__ module (what multiprocessing's spawned children import again).
    script = os.path.abspath(request["argv"][1])
    if not os.path.isfile(script):
        print(f"{sys.executable}: can't open file {script!r}: [Errno 2] No such file or directory", file=sys.stderr)
        sys.exit(2)
    sys.argv = [request["argv"][1], *request["argv"][2:]]
    sys.path[0] = os.path.dirname(script)
    main = types.ModuleType("__main__")
    loader = importlib.machinery.SourceFileLoader("__main__", script)
    main.__dict__.update(__file__=script, __builtins__=builtins, __spec__=None, __package__=None, __cached__=None,
                         __loader__=loader)  # fmt: skip
    sys.modules["__main__"] = main
    # dont_inherit: not this module's `from __future__` flags (postponed annotations), which the script may not have
    exec(compile(Path(script).read_bytes(), script, "exec", dont_inherit=True), main.__dict__)


# ---- the client ------------------------------------------------------------------------------------------------


class Server:
    """One warm server, started on first use by the process that uses it (a test worker), with that process's
    environment or ``start_env``."""

    def __init__(self, start_env: dict[str, str] | None = None) -> None:
        self._proc: subprocess.Popen | None = None
        self._dir = ""
        self.path = ""
        self._start_env = start_env
        self.env: dict[str, str] = {}
        self._lock = threading.Lock()

    def ensure(self) -> bool:
        with self._lock:
            if self._proc is None:
                self._dir = tempfile.mkdtemp(prefix="warm-")
                if len(os.fsencode(self._dir)) > 90:  # a socket's path is at most 104-108 bytes (a long TMPDIR)
                    os.rmdir(self._dir)
                    self._dir = tempfile.mkdtemp(prefix="warm-", dir="/tmp")
                self.path = os.path.join(self._dir, "socket")
                self.env = dict(os.environ if self._start_env is None else self._start_env)
                self._proc = subprocess.Popen(
                    [sys.executable, "-m", "tests.warm", self.path],
                    cwd=REPO,
                    env=self.env,
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.PIPE,
                    text=True,
                )
                atexit.register(self.close)
                if self._proc.stdout.readline().strip() != "ready":
                    self.close()
                    self._proc = None
                    raise RuntimeError("the warm server did not start (its errors are on this worker's stderr)")
            return self._proc.poll() is None

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc else None

    def close(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()
        shutil.rmtree(self._dir, ignore_errors=True)


SERVER = Server()
# The servers of load-time settings other than the worker's, by those settings (`server_for`).
SETTINGS_SERVERS: dict[tuple, Server | None] = {}  # None: it did not start


def _pipe_or_fd(spec, default_fd: int, text: bool):
    """(fd to send, our end as a file or None, fd to close after sending)."""
    if spec is None:
        return default_fd, None, None
    if spec == subprocess.DEVNULL:
        fd = os.open(os.devnull, os.O_RDWR)
        return fd, None, fd
    if spec == subprocess.PIPE:
        r, w = os.pipe()
        return w, open(r, "r" if text else "rb", closefd=True), w
    fd = spec if isinstance(spec, int) else spec.fileno()
    return fd, None, None


class WarmProcess:
    """The part of `subprocess.Popen` the tests use, for a command forked by the warm server."""

    def __init__(self, server: Server, args, cwd, env, stdin, stdout, stderr, text, start_new_session) -> None:
        self.args = list(args)
        self.returncode: int | None = None
        sent, self.stdout, self.stderr, to_close = [], None, None, []
        for i, spec in enumerate((stdin, stdout, stderr)):
            if i == 2 and spec == subprocess.STDOUT:
                sent.append(sent[1])
                continue
            fd, ours, closing = _pipe_or_fd(spec, i, text)
            sent.append(fd)
            if closing is not None:
                to_close.append(closing)
            if i == 1:
                self.stdout = ours
            elif i == 2:
                self.stderr = ours
        umask = os.umask(0)
        os.umask(umask)
        request = {"argv": [str(a) for a in self.args], "cwd": os.path.abspath(cwd or os.getcwd()), "env": env,
                   "new_session": bool(start_new_session), "umask": umask}  # fmt: skip
        self._conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._buffer = b""
        self._readers: list[threading.Thread] = []
        self._output: dict[int, object] = {}
        try:
            self._conn.connect(server.path)
            socket.send_fds(self._conn, [(json.dumps(request) + "\n").encode()], sent)
            reply = self._read_line(None)
            if reply.startswith("error"):
                raise ConnectionError(f"the warm server could not start it: {reply}")
            self.pid = int(reply)
        except BaseException:
            self._conn.close()
            for f in (self.stdout, self.stderr):
                if f is not None:
                    f.close()
            raise
        finally:
            for fd in to_close:
                os.close(fd)

    def _read_line(self, timeout: float | None) -> str | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while b"\n" not in self._buffer:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            self._conn.settimeout(left)
            try:
                more = self._conn.recv(4096)
            except (TimeoutError, BlockingIOError):
                return None
            if not more:
                raise ConnectionError("the warm server went away")
            self._buffer += more
        line, self._buffer = self._buffer.split(b"\n", 1)
        return line.decode()

    def poll(self) -> int | None:
        if self.returncode is None:
            line = self._read_line(0)
            if line is not None:
                self.returncode = os.waitstatus_to_exitcode(int(line))
                self._conn.close()
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self.returncode is None:
            line = self._read_line(timeout)
            if line is None:
                raise subprocess.TimeoutExpired(self.args, timeout)
            self.returncode = os.waitstatus_to_exitcode(int(line))
            self._conn.close()
        return self.returncode

    def communicate(self, input=None, timeout: float | None = None):
        if input is not None:
            raise ValueError("input is not supported by the warm start")

        def drain(i, f):
            self._output[i] = f.read()
            f.close()

        if not self._readers:  # started once: a call after a timeout goes on with the same readers
            self._readers = [threading.Thread(target=drain, args=(i, f), daemon=True)
                             for i, f in ((1, self.stdout), (2, self.stderr)) if f is not None]  # fmt: skip
            for t in self._readers:
                t.start()
        deadline = None if timeout is None else time.monotonic() + timeout
        for t in self._readers:
            t.join(None if deadline is None else max(0.0, deadline - time.monotonic()))
            if t.is_alive():
                raise subprocess.TimeoutExpired(self.args, timeout)
        self.wait(None if deadline is None else max(0.0, deadline - time.monotonic()))
        return self._output.get(1), self._output.get(2)

    def send_signal(self, sig: int) -> None:
        # As Popen's: nothing once the process has ended. The server reaps it at once, so its pid is free sooner
        # than a cold process's, whose zombie holds it until waited for.
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        for f in (self.stdout, self.stderr):
            if f is not None:
                f.close()
        self.wait()


def server_for(args, env: dict[str, str], cold: bool, own_settings: bool) -> Server | None:
    """The warm server to fork the command from, or None where it starts cold."""
    args = [str(a) for a in args]
    if (
        cold
        or os.environ.get("SWAP_TEST_COLD") == "1"
        or len(args) < 2
        or args[0] != sys.executable
        or Path(args[1]).name not in SCRIPTS
        or not SERVER.ensure()
    ):
        return None
    differing = differs_at_load(env)
    if not differing:
        return SERVER
    if not own_settings:
        return None
    # Keyed by what the command sets apart (None: unset), as `differs_at_load` judges: what libraries loaded in the
    # worker added to its environment since (cv2's LD_LIBRARY_PATH) makes no other server.
    settings = {k: env.get(k) for k in differing}
    key = tuple(sorted(settings.items()))
    if key not in SETTINGS_SERVERS:
        start = {k: v for k, v in os.environ.items() if k not in settings}
        SETTINGS_SERVERS[key] = Server({**start, **{k: v for k, v in settings.items() if v is not None}})
    server = SETTINGS_SERVERS[key]
    try:
        return server if server and server.ensure() and not differs_at_load(env, server) else None
    except RuntimeError:  # it did not start (its errors are on this worker's stderr): that setting's commands, cold
        SETTINGS_SERVERS[key] = None
        return None


def Popen(args, *, cwd=None, env=None, stdin=None, stdout=None, stderr=None, text=False, start_new_session=False,
          cold=False, own_settings=False):  # fmt: skip
    """`subprocess.Popen` for an entry point: forked from a warm server where that gives the same process."""
    env = dict(os.environ if env is None else env)
    server = server_for(args, env, cold, own_settings)
    if server is None:
        return subprocess.Popen(args, cwd=cwd, env=env, stdin=stdin, stdout=stdout, stderr=stderr, text=text,
                                start_new_session=start_new_session)  # fmt: skip
    try:
        return WarmProcess(server, args, cwd, env, stdin, stdout, stderr, text, start_new_session)
    except ConnectionError as exc:  # the server could not fork it (or is gone): the same command, cold
        warnings.warn(f"{exc}; starting {args[1]} cold", RuntimeWarning, stacklevel=2)
        return subprocess.Popen(args, cwd=cwd, env=env, stdin=stdin, stdout=stdout, stderr=stderr, text=text,
                                start_new_session=start_new_session)  # fmt: skip


def run(args, *, cwd=None, env=None, capture_output=False, text=False, timeout=None, check=False, stdout=None,
        stderr=None, cold=False, own_settings=False) -> subprocess.CompletedProcess:  # fmt: skip
    """`subprocess.run` through `Popen` above."""
    if capture_output:
        stdout = stderr = subprocess.PIPE
    proc = Popen(args, cwd=cwd, env=env, stdout=stdout, stderr=stderr, text=text, cold=cold, own_settings=own_settings)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        proc.kill()
        exc.stdout, exc.stderr = proc.communicate()
        raise
    done = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    if check:
        done.check_returncode()
    return done


if __name__ == "__main__":
    _become(*_serve(sys.argv[1]))
