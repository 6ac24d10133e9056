"""The paper's own stack beside the project: Keras 3 on TensorFlow against Lightning, on the paper recipe.

Optional: it needs TensorFlow in its own virtualenv (``make keras-venv``), so that the project's environment
stays as it is; ``python -m bench --only keras``. The two are timed in one invocation, one after the other,
on the same episodes (the project's paper-recipe train and val splits, exported encoded and padded), each
for ``epochs`` epochs; the first epoch of each is a warm-up, and the fastest later epoch is reported.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import torch

from bench.common import Recorder, compose
from bench.training import lightning_epoch_times
from src import REPO_ROOT
from src.training.builder import build

GROUPS = ("keras",)
KERAS_PYTHON = REPO_ROOT / ".venv-keras" / "bin" / "python"


def export_splits(dm, path: Path, grid_size: int) -> None:
    """The datamodule's train and val splits as arrays: encoded obs, action (-1 on padding), place (-1 off Place)."""
    arrays = {"grid_size": np.int64(grid_size)}
    for name in ("train", "val"):
        ds = dm.splits[name]
        arrays |= {
            f"{name}_obs": ds.obs.numpy(),
            f"{name}_action": ds.action.numpy(),
            f"{name}_place": ds.place.numpy(),
        }
    np.savez(path, **arrays)


def run(record: Recorder, epochs: int = 4) -> None:
    if not KERAS_PYTHON.exists():
        record("keras", "Keras 3 / TensorFlow, paper recipe", "not run", "no .venv-keras: run `make keras-venv` first")
        return
    cfg = compose(["experiment=paper"])
    torch.set_num_threads(cfg.threads or 1)
    _, dm, module = build(cfg)
    dm.setup()
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "paper.npz"
        export_splits(dm, data, cfg.data.grid_size)
        done = subprocess.run(
            [str(KERAS_PYTHON), str(REPO_ROOT / "bench" / "keras_fit.py"), str(data), str(epochs)],
            capture_output=True,
            text=True,
            check=False,
        )
    if done.returncode != 0:
        raise RuntimeError(f"bench/keras_fit.py failed:\n{done.stderr[-3000:]}")
    keras_out = json.loads(done.stdout.strip().splitlines()[-1])
    keras_epoch = min(keras_out["epoch_seconds"][1:])
    ours = lightning_epoch_times(module, dm, epochs)
    our_epoch = min(ours[1:])
    steps = keras_out["steps_per_epoch"]
    record(
        "keras",
        f"Keras {keras_out['keras']} ({keras_out['backend']}): paper recipe, s/epoch",
        f"{keras_epoch:.2f} s",
        f"fastest of epochs 2-{epochs}; {steps} steps of batch 4, validation included; TensorFlow's default threads",
    )
    record(
        "keras",
        "this project (Lightning), same episodes and network: s/epoch",
        f"{our_epoch:.2f} s",
        f"fastest of epochs 2-{epochs}; {cfg.threads or 'all'} thread(s), as experiment=paper runs",
    )
    record(
        "keras",
        "Keras / this project, seconds per epoch",
        f"{keras_epoch / our_epoch:.1f}x",
        "measured one after the other",
    )
    last = keras_out["last"]
    record(
        "keras",
        f"Keras after {epochs} epochs: val action / x accuracy (weighted)",
        f"{last.get('val_action_accuracy', float('nan')):.3f} / {last.get('val_x_accuracy', float('nan')):.3f}",
        "a sanity check that Keras learns the same task",
    )
