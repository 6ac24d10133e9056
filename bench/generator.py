"""Expert data generation: the reference (one episode at a time) and the batched generator."""

from __future__ import annotations

import statistics
import time

from bench.common import Recorder

GROUPS = ("generator",)


def run(record: Recorder, repeats: int = 5) -> None:
    from src.data.datamodule import ExpertDataModule
    from src.data.encoding import DiscreteEncoder
    from src.data.generator import generate_episodes, generate_padded_batched
    from src.task.world import FailureModel

    failures = FailureModel(0.2, 0.2, 0.0)
    for label, gen, n in (
        ("reference", lambda n, r: generate_episodes(n, 10, failures, seed=[99, r]), 3000),
        ("batched", lambda n, r: generate_padded_batched(n, 10, failures, seed=[99, r]), 30000),
    ):
        times = []
        for r in range(repeats):
            t0 = time.perf_counter()
            gen(n, r)
            times.append(time.perf_counter() - t0)
        record(
            "generator",
            f"{label} generator: episodes per second (failure_p 0.2)",
            f"{n / statistics.median(times):,.0f}/s",
            f"{n} episodes per call; goal >= 50,000/s",
        )
    for generator in ("reference", "batched"):
        dm = ExpertDataModule(DiscreteEncoder(10), cache_dir=None, generator=generator)
        for split in ("train", "long"):
            ts = []
            for _ in range(3):
                t0 = time.perf_counter()
                dm.build_split(split)
                ts.append(time.perf_counter() - t0)
            what = "paper train split (3000 episodes)" if split == "train" else "long split (1000 of 31-100 steps)"
            record("generator", f"{generator}: build the {what}", f"{statistics.median(ts):.2f} s", "")
