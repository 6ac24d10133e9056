"""What an evaluation keeps of each episode: one JSON line, and on the arm an offscreen video."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


class JsonlRecorder:
    """Appends one JSON line per episode and flushes, so a crash loses at most the episode in flight."""

    def __init__(self, path: Path, policy: str, condition: dict):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.policy, self.condition = policy, condition
        self._f = self.path.open("a")

    def __call__(self, episode: dict) -> None:
        self._f.write(json.dumps({"policy": self.policy, **self.condition, **episode}) + "\n")
        self._f.flush()

    def close(self) -> None:
        self._f.close()


class FrameRecorder:
    """Records an offscreen frame every ``every``-th control step of a robosuite env by wrapping its ``step``.

    MuJoCo's offscreen buffer is bottom-up, so frames are flipped to upright here.
    """

    def __init__(self, scene, camera: str, width: int, height: int, every: int = 2):
        self.scene, self.camera, self.size, self.every = scene, camera, (width, height), every
        self.frames: list[np.ndarray] = []
        self._n = 0
        self._step = scene.step
        scene.step = self._recording_step

    def _recording_step(self, action):
        out = self._step(action)
        self._n += 1
        if self._n % self.every == 0:
            self.frames.append(self.snapshot())
        return out

    def snapshot(self) -> np.ndarray:
        w, h = self.size
        return self.scene.sim.render(width=w, height=h, camera_name=self.camera)[::-1].copy()

    def close(self) -> None:
        self.scene.step = self._step

    def write(self, mp4: Path, png: Path) -> None:
        """The frames as an H.264 mp4 at the recorded rate, and the last view as a PNG."""
        import imageio.v2 as imageio

        frames = self.frames or [self.snapshot()]
        fps = max(1, int(self.scene.control_freq / self.every))
        with imageio.get_writer(mp4, fps=fps, codec="libx264", quality=7, macro_block_size=8) as w:
            for f in frames:
                w.append_data(f)
        imageio.imwrite(png, self.snapshot())
