"""What an evaluation keeps of each episode: one JSON line, and on the arm an offscreen video."""

from __future__ import annotations

import contextlib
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

    def __init__(self, scene, camera: str, width: int, height: int, every: int = 2, caption=None, overlay=None):
        self.scene, self.camera, self.size, self.every = scene, camera, (width, height), every
        self.caption = caption  # () -> lines of text drawn on each frame
        self.overlay = overlay  # frame -> the frame with marks drawn on it (the camera observer's cells)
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
        frame = self.scene.sim.render(width=w, height=h, camera_name=self.camera)[::-1].copy()
        if self.overlay is not None:
            frame = self.overlay(frame)
        return self._captioned(frame) if self.caption is not None else frame

    def _captioned(self, frame: np.ndarray) -> np.ndarray:
        import cv2

        lines = self.caption()
        scale = frame.shape[0] / 600
        band = int(14 + 26 * scale * len(lines))
        frame[:band] = (0.35 * frame[:band]).astype(frame.dtype)  # a dark band keeps the text readable
        for k, line in enumerate(lines):
            y = int(26 * scale * (k + 1))
            cv2.putText(
                frame,
                line,
                (10, y),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.7 * scale,
                (255, 255, 255),
                max(1, int(2 * scale)),
                cv2.LINE_AA,
            )
        return frame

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


def video_watch(env, out_dir: Path):
    """``watch(i)`` for `evaluate_policy`: records the episodes ``env.filmed`` names (``env.video.episodes``) on the
    arm, else None."""
    filmed = getattr(env, "filmed", ())
    if not filmed:
        return None
    video = env.video

    @contextlib.contextmanager
    def watch(i: int):
        if i not in filmed:
            yield
            return
        recorder = FrameRecorder(
            env.scene,
            env.camera,
            video["width"],
            video["height"],
            video["every"],
            caption=getattr(env, "caption", None),
            overlay=getattr(env, "overlay", None),
        )
        try:
            yield
        finally:
            recorder.close()
            recorder.write(out_dir / f"episode_{i:03d}.mp4", out_dir / f"episode_{i:03d}_final.png")

    return watch
