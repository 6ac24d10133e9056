"""On-disk cache of generated splits, keyed by a hash of the data config, with a checksum.

A cache file is ``<dir>/<key>.npz``; its sidecar ``<key>.json`` holds the config it was made from
and the SHA-256 of the npz. A missing, unreadable or mismatching file is rebuilt, never used.
Writes go to a temporary file that is renamed into place, so a crash leaves no half-written cache.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from src.config.errors import ConfigError

log = logging.getLogger(__name__)

# Bump when the generator's output for a given config changes, so old caches are not reused.
GENERATOR_VERSION = 1


def config_key(config: dict) -> str:
    blob = json.dumps({"generator_version": GENERATOR_VERSION, **config}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _umask() -> int:
    """The process's umask, read without setting it (``os.umask`` would change it for every thread meanwhile)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)  # no /proc: the one portable way, briefly
    os.umask(mask)
    return mask


def _atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(Path(tmp))
        # mkstemp makes the file 0600; a cache shared by a group needs the mode any new file would get.
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def load_or_build(
    cache_dir: str | os.PathLike | None, config: dict, build: Callable[[], dict[str, np.ndarray]]
) -> tuple[dict[str, np.ndarray], str]:
    """Arrays for ``config``: from the cache if it is intact, else built and cached.

    Returns the arrays and one of "hit", "built" or "rebuilt" (the cache was damaged).
    """
    if cache_dir is None:
        return build(), "built"
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    key = config_key(config)
    data_path, meta_path = cache_dir / f"{key}.npz", cache_dir / f"{key}.json"
    for path in (data_path, meta_path):
        if path.exists() and not path.is_file():  # not damage to rebuild over: something of a user's is there
            raise ConfigError(
                f"paths.cache_dir={str(cache_dir)!r}: {path.name} there is a directory, where this split's cache file "
                "belongs; move it away, or use another paths.cache_dir"
            )
    status = "built"
    if data_path.exists() or meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text())
            if meta["sha256"] != _sha256(data_path):
                raise ValueError("checksum mismatch")
            with np.load(data_path, allow_pickle=False) as f:
                arrays = {k: f[k] for k in f.files}
            return arrays, "hit"
        except Exception as exc:  # any damage means: rebuild, never use
            log.warning("dataset cache %s is damaged (%s); rebuilding it", data_path, exc)
            status = "rebuilt"
    arrays = build()

    def write_npz(path: Path) -> None:
        with path.open("wb") as f:
            np.savez(f, **arrays)

    _atomic_write(data_path, write_npz)
    meta = {"config": config, "generator_version": GENERATOR_VERSION, "sha256": _sha256(data_path)}
    _atomic_write(meta_path, lambda p: p.write_text(json.dumps(meta, indent=1, sort_keys=True)))
    return arrays, status
