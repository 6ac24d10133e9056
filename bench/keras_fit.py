"""The paper's stack on the paper recipe: Keras 3 on TensorFlow, run by `bench/keras_reference.py` in `.venv-keras`.

    .venv-keras/bin/python bench/keras_fit.py data.npz EPOCHS

The same network as `experiment=paper` (Masking, 3 x LSTM(50) with sequences out, three softmax heads),
Keras's defaults everywhere (initialisers, Adam, equal-weight sum of the three sparse cross-entropies), batch
4, and the same episodes: ``data.npz`` holds the encoded, padded train and val splits that the project
trains on. The action loss is weighted by the real-step mask and the x/y losses by the Place-step mask, as
the project scores them. Prints one JSON line: seconds per epoch (validation included) and the last
epoch's metrics. Imports nothing from the project: it runs in its own virtualenv.
"""

from __future__ import annotations

import json
import sys
import time

import keras
import numpy as np


class EpochTimes(keras.callbacks.Callback):
    def __init__(self):
        super().__init__()
        self.times, self._t = [], 0.0

    def on_epoch_begin(self, epoch, logs=None):
        self._t = time.perf_counter()

    def on_epoch_end(self, epoch, logs=None):  # after Keras's validation pass
        self.times.append(time.perf_counter() - self._t)


def split(d, name: str):
    obs, action, place = d[f"{name}_obs"], d[f"{name}_action"], d[f"{name}_place"]
    mask = (action >= 0).astype("float32")
    place_mask = (place[..., 0] >= 0).astype("float32")
    obs = obs * mask[..., None]  # padded steps all zero, for the Masking layer
    targets = {"action": np.maximum(action, 0), "x": np.maximum(place[..., 0], 0), "y": np.maximum(place[..., 1], 0)}
    weights = {"action": mask, "x": place_mask, "y": place_mask}
    return obs, targets, weights


def main() -> int:
    path, epochs = sys.argv[1], int(sys.argv[2])
    d = np.load(path)
    (x_tr, y_tr, w_tr), (x_va, y_va, w_va) = split(d, "train"), split(d, "val")
    grid = int(d["grid_size"])
    keras.utils.set_random_seed(0)
    inp = keras.Input(shape=x_tr.shape[1:])
    h = keras.layers.Masking(0.0)(inp)
    for _ in range(3):
        h = keras.layers.LSTM(50, return_sequences=True)(h)
    outputs = {
        "action": keras.layers.Dense(4, activation="softmax", name="action")(h),
        "x": keras.layers.Dense(grid, activation="softmax", name="x")(h),
        "y": keras.layers.Dense(grid, activation="softmax", name="y")(h),
    }
    model = keras.Model(inp, outputs)
    loss = {k: "sparse_categorical_crossentropy" for k in outputs}
    model.compile(optimizer=keras.optimizers.Adam(), loss=loss, weighted_metrics={k: ["accuracy"] for k in outputs})
    timer = EpochTimes()
    hist = model.fit(
        x_tr,
        y_tr,
        sample_weight=w_tr,
        batch_size=4,
        epochs=epochs,
        validation_data=(x_va, y_va, w_va),
        callbacks=[timer],
        verbose=0,
    )
    last = {k: float(v[-1]) for k, v in hist.history.items()}
    print(
        json.dumps(
            {
                "epoch_seconds": timer.times,
                "steps_per_epoch": -(-len(x_tr) // 4),
                "last": last,
                "keras": keras.__version__,
                "backend": keras.backend.backend(),
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
