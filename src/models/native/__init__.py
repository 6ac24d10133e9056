"""The fused loss's C kernel (softmax_ce.c), built on first use with the system C compiler and loaded with ctypes.

Why C: right after the LSTM's kernels, each small torch op costs ~10 µs of dispatch at batch 4 (code paths
gone cold), and the heads' softmax cross-entropy, gradient and counts take ~30 of them; one call does their
work in a few µs (docs/performance.md). Where no compiler works, `softmax_ce_kernel` returns None and the
fused op runs the same computation as torch ops (src/models/fused.py); it logs the reason once.

The library is cached under ``$SWAP_NATIVE_CACHE`` (default ``<repo>/.cache/native``), named by a hash of the
source and the compiler command, and written atomically, so parallel sweep jobs can build it at once.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from functools import cache
from pathlib import Path

from src import REPO_ROOT

log = logging.getLogger(__name__)
SOURCE = Path(__file__).with_name("softmax_ce.c")
# Portable flags (no -march=native): the cache may be shared by machines with different CPUs.
CFLAGS = ("-O2", "-shared", "-fPIC")


def cache_dir() -> Path:
    return Path(os.environ.get("SWAP_NATIVE_CACHE") or REPO_ROOT / ".cache" / "native")


def _build() -> Path:
    compiler = os.environ.get("CC") or "cc"
    if shutil.which(compiler) is None:
        raise OSError(f"no C compiler {compiler!r} on PATH (set CC to one)")
    source = SOURCE.read_bytes()
    tag = hashlib.sha256(source + " ".join((compiler, *CFLAGS)).encode()).hexdigest()[:16]
    out = cache_dir() / f"softmax_ce-{tag}.so"
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        built = Path(tmp) / out.name
        proc = subprocess.run([compiler, *CFLAGS, "-o", str(built), str(SOURCE), "-lm"], capture_output=True,
                              text=True, timeout=120)  # fmt: skip
        if proc.returncode != 0:
            raise OSError(
                f"{compiler} failed: {proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else proc.returncode}"
            )
        os.replace(built, out)
    return out


@cache
def softmax_ce_kernel():
    """The ctypes function ``swap_softmax_ce`` (signature in softmax_ce.c), or None where it cannot be built
    or loaded, or ``SWAP_NATIVE=0`` turns it off."""
    if os.environ.get("SWAP_NATIVE", "1") == "0":
        return None
    try:
        # PyDLL keeps the GIL during the call (a few µs): callers may share its scratch buffer.
        fn = ctypes.PyDLL(str(_build())).swap_softmax_ce
    except (OSError, subprocess.SubprocessError) as exc:
        log.warning("fused loss: the C kernel is not available (%s); using its torch implementation", exc)
        return None
    p, i = ctypes.c_void_p, ctypes.c_int64
    fn.argtypes = [p, i, i, p, p, i, p, p, p, p]
    fn.restype = None
    return fn
