"""Benchmarks: print a table and write docs/benchmarks.md with the machine description.

Every figure is a median over repeats; ratios compare runs measured in the same invocation.

    python -m bench                  # everything quick (a few minutes)
    python -m bench --full           # also a full 150-epoch paper run and time-to-accuracy runs (~10 min more)
    python -m bench --only planner generator
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from src import REPO_ROOT

RESULTS: list[tuple[str, str, str, str]] = []  # (group, measure, value, note)


def record(group: str, measure: str, value: str, note: str = "") -> None:
    RESULTS.append((group, measure, value, note))
    print(f"{group:10s} {measure:58s} {value:>16s}  {note}", flush=True)


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{cpu}; {os.cpu_count()} cores; Python {platform.python_version()}; torch {torch.__version__}; "
            f"load average at start {load:.2f}")  # fmt: skip


def compose(overrides: list[str]):
    from hydra import compose as hcompose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import open_dict

    import src  # noqa: F401

    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(REPO_ROOT / "conf")):
        cfg = hcompose(config_name="train", overrides=overrides)
    with open_dict(cfg):
        cfg.paths.output_dir = str(REPO_ROOT / "outputs" / "bench")
    return cfg


def build(cfg):
    import hydra
    from omegaconf import OmegaConf

    from src.data.encoding import build_encoder

    encoder = build_encoder(cfg.encoding.name, cfg.data.grid_size)
    dm = hydra.utils.instantiate(cfg.data, encoder=encoder)
    dm.setup()
    net_cfg = OmegaConf.to_container(cfg.model.net, resolve=True)
    net_cfg.update(input_size=encoder.input_size, grid_size=cfg.data.grid_size)
    return dm, hydra.utils.instantiate(net_cfg), encoder


# --- training -------------------------------------------------------------------------------------
def bench_training(epochs: int = 3, rounds: int = 3) -> None:
    """Lightning and a plain PyTorch loop on the same data, network, optimizer and thread count.

    The two alternate for ``rounds`` rounds of ``epochs`` epochs each (the first epoch of each round
    is a warm-up and is dropped), so that a slow spell of a shared machine hits both alike.
    """
    import hydra
    import lightning as L

    from src.models.metrics import step_stats
    from src.models.module import PlannerModule

    cfg = compose(["experiment=paper"])  # the paper's data, network and optimizer; the Trainer is built here
    threads = cfg.threads or os.cpu_count()
    torch.set_num_threads(threads)
    dm, _, enc = build(cfg)
    steps_per_epoch = len(dm.train_dataloader())
    make_optimizer = hydra.utils.instantiate(cfg.model.optimizer)

    class EpochTimer(L.Callback):
        def __init__(self):
            self.times, self._t = [], 0.0

        def on_train_epoch_start(self, trainer, module):
            self._t = time.perf_counter()

        def on_train_epoch_end(self, trainer, module):
            self.times.append(time.perf_counter() - self._t)

    def lightning_epochs() -> list[float]:
        _, net, _ = build(cfg)
        module = PlannerModule(net, optimizer=make_optimizer, encoder_config=enc.config())
        timer = EpochTimer()
        trainer = L.Trainer(accelerator="cpu", max_epochs=epochs, logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                            deterministic=True, callbacks=[timer])  # fmt: skip
        trainer.fit(module, datamodule=dm)
        # Train epoch time includes the validation pass that Lightning runs inside it.
        return timer.times[1:]

    def plain_epochs() -> list[float]:
        _, net, _ = build(cfg)
        opt = make_optimizer(params=net.parameters())
        times = []
        for _ in range(epochs):
            t0 = time.perf_counter()
            net.train()
            for batch in dm.train_dataloader():
                a, x, y, _ = net(batch["obs"])
                al, gl, _ = step_stats(a, x, y, batch)
                opt.zero_grad()
                (al + gl).backward()
                opt.step()
            net.eval()
            with torch.inference_mode():
                for batch in dm.val_dataloader():
                    step_stats(*net(batch["obs"])[:3], batch)
            times.append(time.perf_counter() - t0)
        return times[1:]

    def lstm_kernel_epochs() -> list[float]:
        """Only the recurrent core's forward and backward on the same batches: the floor of a step."""
        _, net, _ = build(cfg)
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            for batch in dm.train_dataloader():
                h, _ = net.rnn(batch["obs"])
                h.sum().backward()
            times.append(time.perf_counter() - t0)
        return times[1:]

    lightning, plain, kernel = [], [], []
    for _ in range(rounds):
        L.seed_everything(0, verbose=False)
        lightning += lightning_epochs()
        plain += plain_epochs()
        kernel += lstm_kernel_epochs()
    lightning_epoch, plain_epoch = statistics.median(lightning), statistics.median(plain)
    note = f"median of {len(lightning)} epochs; {threads} thread(s)"
    record("train", "paper recipe: seconds per epoch (Lightning, incl. validation)", f"{lightning_epoch:.2f} s", note)
    record(
        "train",
        "paper recipe: optimizer steps per second at batch 4",
        f"{steps_per_epoch / lightning_epoch:.0f}/s",
        f"{steps_per_epoch} steps/epoch",
    )
    record(
        "train",
        "paper recipe: 150 epochs, extrapolated from the epoch median",
        f"{150 * lightning_epoch / 60:.1f} min",
        "goal <= 5 min; without per-epoch checkpointing and MLflow logging",
    )
    record("train", "plain PyTorch loop: seconds per epoch (same data, incl. validation)", f"{plain_epoch:.2f} s", note)
    record(
        "train", "Lightning overhead (Lightning / plain loop)", f"{lightning_epoch / plain_epoch:.2f}x", "goal <= 1.2x"
    )
    kernel_step = statistics.median(kernel) / steps_per_epoch
    record(
        "train",
        "nn.LSTM forward + backward alone, per step (the bound)",
        f"{1e3 * kernel_step:.2f} ms",
        f"{kernel_step * steps_per_epoch / plain_epoch:.0%} of a plain-loop epoch; "
        f"150 epochs of it alone: {150 * kernel_step * steps_per_epoch / 60:.1f} min",
    )


def bench_full_runs() -> None:
    """Real runs through train.py: 150-epoch paper recipe and time to val/action_acc >= 0.973."""
    import re

    for exp in ("paper", "fast"):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "train.py", f"experiment={exp}", "callbacks.progress_bar=null",
                               "logger.experiment_name=bench", f"logger.run_name=bench-{exp}"],
                              cwd=REPO_ROOT, capture_output=True, text=True)  # fmt: skip
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            record("full runs", f"experiment={exp}", "FAILED", proc.stderr.strip().splitlines()[-1][:80])
            continue
        from mlflow.tracking import MlflowClient

        client = MlflowClient(f"sqlite:///{REPO_ROOT}/mlruns/mlflow.db")
        run = client.search_runs(
            [client.get_experiment_by_name("bench").experiment_id], order_by=["attributes.start_time DESC"]
        )[0]
        m = run.data.metrics
        record(
            "full runs",
            f"experiment={exp}: fit wall time",
            f"{m['time/fit_seconds'] / 60:.1f} min",
            f"whole command {wall / 60:.1f} min",
        )
        t = m.get("time/to_target_seconds")
        record(
            "full runs",
            f"experiment={exp}: wall s to val/action_acc >= 0.973",
            f"{t:.0f} s" if t else "not reached",
            re.sub(r"\s+", " ", run.info.run_id[:8]),
        )


# --- generator ------------------------------------------------------------------------------------
def bench_generator(repeats: int = 5) -> None:
    from src.data.datamodule import SwapDataModule
    from src.data.encoding import DiscreteEncoder
    from src.data.generator import generate_episodes, generate_padded_batched
    from src.data.world import FailureModel

    failures = FailureModel(0.2, 0.2, 0.0)
    for label, gen, n in (("reference", lambda n, r: generate_episodes(n, 10, failures, seed=[99, r]), 3000),
                          ("batched", lambda n, r: generate_padded_batched(n, 10, failures, seed=[99, r]), 30000)):  # fmt: skip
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
        dm = SwapDataModule(DiscreteEncoder(10), cache_dir=None, generator=generator)
        for split in ("train", "long"):
            ts = []
            for _ in range(3):
                t0 = time.perf_counter()
                dm.build_split(split)
                ts.append(time.perf_counter() - t0)
            what = "paper train split (3000 episodes)" if split == "train" else "long split (1000 of 31-100 steps)"
            record("generator", f"{generator}: build the {what}", f"{statistics.median(ts):.2f} s", "")


# --- planner and grid -----------------------------------------------------------------------------
def bench_planner(calls: int = 20000) -> None:
    from threadpoolctl import threadpool_limits

    from src.data.encoding import DiscreteEncoder
    from src.data.world import FailureModel
    from src.evaluation import evaluate_policy
    from src.models.networks import RecurrentPlanner
    from src.planner import ExpertPolicy, Planner

    torch.set_num_threads(1)
    threadpool_limits(1)
    torch.manual_seed(0)
    enc = DiscreteEncoder(10)
    for hidden, label in ((50, "lstm3 (50 units)"), (128, "lstm3_wide (128 units)")):
        planner = Planner(RecurrentPlanner(enc.input_size, 10, hidden_size=hidden), enc)
        obs = {"cube_a": (3, 4), "cube_b": (7, 1), "gripper_full": False, "temp": (0, 9)}
        planner.reset()
        for _ in range(500):
            planner.act(obs)
        lat = np.empty(calls)
        for i in range(calls):
            t0 = time.perf_counter_ns()
            planner.act(obs)
            lat[i] = time.perf_counter_ns() - t0
            if i % 50 == 0:
                planner.reset()
        record("planner", f"act() latency, {label}, median / p99", f"{np.median(lat) / 1e3:.1f} / {np.percentile(lat, 99) / 1e3:.1f} us",
               "one thread; goal <= 100 us median")  # fmt: skip

    # The same decision through nn.LSTM (one step, carried state, torch.inference_mode): the path
    # `act()` replaced with NumPy, for the ratio.
    for hidden, label in ((50, "lstm3 (50 units)"), (128, "lstm3_wide (128 units)")):
        net = RecurrentPlanner(enc.input_size, 10, hidden_size=hidden).eval()
        x1 = torch.from_numpy(enc.encode_one((3, 4, 7, 1, 0, 0, 9))).view(1, 1, -1)
        lat, state = np.empty(calls // 4), None
        with torch.inference_mode():
            for i in range(len(lat)):
                t0 = time.perf_counter_ns()
                a, px, py, state = net(x1, state)
                int(a[0, -1].argmax()), int(px[0, -1].argmax()), int(py[0, -1].argmax())
                lat[i] = time.perf_counter_ns() - t0
                if i % 50 == 0:
                    state = None
        record("planner", f"one step through nn.LSTM (inference_mode), {label}, median", f"{np.median(lat) / 1e3:.1f} us",
               "one thread; what act() would cost without its NumPy path")  # fmt: skip

    net = RecurrentPlanner(enc.input_size, 10)
    batch = 4096
    x = torch.zeros(batch, 1, enc.input_size)
    with torch.inference_mode():
        state, ts = None, []
        for _ in range(30):
            t0 = time.perf_counter()
            *_, state = net(x, state)
            ts.append(time.perf_counter() - t0)
    record(
        "planner",
        f"batched step, {batch} episodes at once (nn.LSTM, lstm3)",
        f"{batch / statistics.median(ts):,.0f} decisions/s",
        "one thread; what batched grid rollouts use",
    )

    # The expert finishes in ~9.4 decisions; the untrained LSTM wanders to the 100-step budget, so
    # decisions per second is the comparable figure.
    for name, policy in (("expert", ExpertPolicy(10)), ("lstm3 (untrained)", Planner(net, enc))):
        ts, decisions = [], 0.0
        for r in range(3):
            t0 = time.perf_counter()
            summary = evaluate_policy(policy, 300, FailureModel(0.2, 0.2, 0.0), seed=r)
            ts.append(time.perf_counter() - t0)
            decisions = summary["steps_mean"] * 300
        med = statistics.median(ts)
        record(
            "grid",
            f"closed-loop episodes per second, {name} policy",
            f"{300 / med:,.0f}/s",
            f"{decisions / med:,.0f} decisions/s; failure_p 0.2",
        )


def bench_batched_grid(episodes: int = 4000) -> None:
    """Closed-loop grid rollouts with all episodes stepped as one batch (`src.envs.batch_rollout`)."""
    from threadpoolctl import threadpool_limits

    from src.data.encoding import DiscreteEncoder
    from src.data.world import FailureModel
    from src.envs.batch_rollout import BatchExpert, BatchPlanner, rollout_batch, summarize_batch
    from src.models.networks import RecurrentPlanner
    from src.planner import Planner

    torch.set_num_threads(1)
    threadpool_limits(1)
    torch.manual_seed(0)
    enc = DiscreteEncoder(10)
    policies = {"expert": lambda: BatchExpert(10)}
    for hidden, label in ((50, "lstm3"), (128, "lstm3_wide")):
        net = RecurrentPlanner(enc.input_size, 10, hidden_size=hidden)
        policies[f"{label} (untrained)"] = lambda net=net: BatchPlanner(Planner(net, enc))
    for name, make in policies.items():
        runs = [summarize_batch(rollout_batch(make(), episodes, FailureModel(0.2, 0.2, 0.0), seed=r)) for r in range(3)]
        eps = statistics.median(r["episodes_per_s"] for r in runs)
        dec = statistics.median(r["decisions_per_s"] for r in runs)
        record("grid", f"batched closed loop, {name}: episodes per second", f"{eps:,.0f}/s",
               f"{episodes} episodes as one batch; {dec:,.0f} decisions/s; one thread")  # fmt: skip


def bench_robosuite(episodes: int = 3) -> None:
    try:
        from src.envs.robosuite_eval import benchmark_robosuite
    except ImportError as exc:  # pragma: no cover - robosuite is a pinned dependency
        record("robosuite", "not available", "-", str(exc))
        return
    for measure, value, note in benchmark_robosuite(episodes):
        record("robosuite", measure, value, note)


BENCHES = {
    "training": bench_training,
    "generator": bench_generator,
    "planner": bench_planner,
    "grid": bench_batched_grid,
    "robosuite": bench_robosuite,
}


# Row groups each bench writes (the full runs write their own group).
ROW_GROUPS = {"training": {"train"}, "generator": {"generator"}, "planner": {"planner", "grid"}, "grid": {"grid"},
              "robosuite": {"robosuite"}, "full": {"full runs"}}  # fmt: skip
HEADER = "| group | measure | value | note |"


def write_markdown(path: Path, desc: str, argv: list[str], ran: list[str]) -> None:
    """Write the table. With --only, rows of the groups not re-run are kept from the existing file,
    and the list of runs says which invocation measured which groups."""
    now = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    fresh = set().union(*(ROW_GROUPS[name] for name in ran))
    runs, kept = [], []
    if path.exists() and set(ran) != set(ROW_GROUPS):
        text = path.read_text().splitlines()
        runs = [line for line in text if line.startswith("- `python -m bench")]
        in_table = False
        for line in text:
            if line == HEADER:
                in_table = True
            elif in_table and line.startswith("| ") and line.split(" | ")[0][2:] not in fresh:
                kept.append(line)
        # Drop earlier runs whose every group has been measured again.
        runs = [r for r in runs if not set(r.split("groups: ")[-1].split(", ")) <= fresh]
    command = " ".join(["python -m bench", *argv])
    runs.append(f"- `{command}` at {now}; {desc}; groups: {', '.join(sorted(fresh))}")
    lines = ["# Benchmarks", "", "Written by `make bench` (`python -m bench [--full] [--only ...]`). Each run lists the",
             "groups it measured; a group's rows come from the last run that lists it.", "", *runs,
             "", "Values are medians over repeats; ratios compare runs of one invocation. This shared 2-core VM",
             "drifts: the same code measured up to ~1.9x slower in one session's later hours, so compare",
             "within a run, not across runs.", "", HEADER, "|---|---|---|---|"]  # fmt: skip
    lines += kept + [f"| {g} | {m} | {v} | {n} |" for g, m, v, n in RESULTS]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", nargs="*", choices=sorted(BENCHES), help="run only these groups")
    p.add_argument("--full", action="store_true", help="also run full paper/fast trainings (about 10 min)")
    p.add_argument("--out", default=str(REPO_ROOT / "docs" / "benchmarks.md"))
    args = p.parse_args(argv)
    desc = machine()
    print(desc)
    for name in args.only or BENCHES:
        BENCHES[name]()
    ran = list(args.only or BENCHES)
    if args.full:
        bench_full_runs()
        ran.append("full")
    write_markdown(Path(args.out), desc, argv, ran)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
