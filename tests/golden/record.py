"""Fixed-seed results: ``python -m tests.golden.record [--save]``.

What holds where (docs/reproducibility.md):

- **On one machine, bit for bit.** A fixed-seed tiny ``train.py`` run and two ``evaluate.py`` runs of its checkpoint
  give the same numbers before and after a change. PyTorch picks its CPU kernels (ATen's vectorised paths, oneDNN's
  LSTM) by the instruction set it finds, and their float rounding differs, so each processor kind has its own record,
  ``expected/<machine_key()>.json``. ``--save`` writes the record of the machine it runs on.
- **On any machine, exactly.** The checkpoint stored in ``golden/checkpoint.ckpt``, evaluated with fixed seeds, gives
  the same episode outcomes everywhere (``stored_checkpoint.json``): decisions are argmaxes, which the last bits of a
  logit do not change here.
- **On any machine, to a tolerance.** The fixed-seed run's final validation accuracies stay within
  `TRAINING_TOLERANCE` of every record (measured across instruction sets: docs/reproducibility.md).

It drives only the entry points (``train.py``, ``evaluate.py``), as a user runs them, so it runs unchanged across a
change of layout. Where each record was made: docs/reproducibility.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
from pathlib import Path

GOLDEN = Path(__file__).resolve().parent
REPO = GOLDEN.parents[1]
EXPECTED = GOLDEN / "expected"
STORED_CHECKPOINT = GOLDEN / "checkpoint.ckpt"
STORED_OUTCOMES = GOLDEN / "stored_checkpoint.json"
# Wall-clock figures differ on every run; everything else must not.
TIMING_KEYS = ("latency_median_us", "latency_p99_us", "episodes_per_s", "decisions_per_s")
# Metric prefixes that measure the machine, not the run.
MACHINE_METRICS = ("time/", "system/")
TRAIN_OVERRIDES = ("debug=tiny", "seed=3", "data.n_train=3000", "data.n_val=200", "trainer.max_epochs=6",
                   "data.batch_size=16", "model.optimizer.lr=0.01", "logger.experiment_name=golden")  # fmt: skip
EVALUATIONS = {"eval_grid": [], "eval_grid_batched": ["eval.batched=true"]}
# On the CPU wherever the tests run, as the training is (trainer.accelerator=cpu): where torch sees a GPU,
# eval.device=auto would put the batched network there, whose rounding no record is of.
EVAL_OVERRIDES = ("eval.episodes=300", "eval.baselines=[expert]", "eval.seed=5", "eval.device=cpu")
# How far the fixed-seed run's final validation accuracies may move across instruction sets: about twice the
# widest spread of any epoch over seven records (0.035 and 0.051: docs/reproducibility.md). Its losses and
# sequence accuracy spread wider (0.15 for val/seq_acc), so they are checked on one machine only.
TRAINING_TOLERANCE = {"val/action_acc": 0.08, "val/arg_acc": 0.08}


def _cpuinfo() -> tuple[str, set[str]]:
    """The processor's vendor id and its flags, from /proc/cpuinfo (empty where there is none)."""
    vendor, flags = "", ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("vendor_id") and not vendor:
                vendor = line.split(":", 1)[1].strip()
            if line.startswith(("flags", "Features")) and not flags:
                flags = line.split(":", 1)[1]
    except OSError:
        pass
    return vendor, set(flags.split())


def cpu_level() -> str:
    """The widest vector instruction set of this processor that PyTorch's CPU kernels use (x86), or the machine."""
    flags = _cpuinfo()[1]
    if {"avx512f", "avx512bw", "avx512vl", "avx512dq"} <= flags:
        return "avx512"
    if "avx2" in flags:
        return "avx2"
    if "sse4_1" in flags:
        return "sse41"
    return "base"


def cpu_tier() -> str:
    """`cpu_level`, refined where oneDNN picks finer kernel tiers on AVX-512 (VNNI, BF16, AMX)."""
    level, flags = cpu_level(), _cpuinfo()[1]
    if level == "avx512":
        for flag, tier in (("amx_tile", "avx512_amx"), ("avx512_bf16", "avx512_bf16"), ("avx512_vnni", "avx512_vnni")):
            if flag in flags:
                return tier
    return level


# The vendor ids that pick different BLAS paths (MKL dispatches on them).
VENDORS = {"GenuineIntel": "intel", "AuthenticAMD": "amd"}
# ONEDNN_MAX_CPU_ISA values that name exactly one of `cpu_tier`'s tiers.
ONEDNN_LEVELS = {
    "sse41": "sse41",
    "avx2": "avx2",
    "avx512_core": "avx512",
    "avx512_core_vnni": "avx512_vnni",
    "avx512_core_bf16": "avx512_bf16",
    "avx512_core_amx": "avx512_amx",
}


def machine_key(kernels: dict[str, str] | None = None) -> str:
    """What decides the float rounding of a CPU run: the architecture, the processor's vendor and vector tier, the
    ATen kernels PyTorch took (``ATEN_CPU_CAPABILITY`` caps them) and the cap on oneDNN's (``ONEDNN_MAX_CPU_ISA``).

    ``kernels``: environment variables the runs get on top of this process's (see `record`); their ATen level is
    read from a process started with them, since this one's torch has already chosen its own."""
    if kernels:
        env = {**os.environ, **kernels}
        ask = "import torch; print(torch.backends.cpu.get_cpu_capability())"
        aten = subprocess.run([sys.executable, "-c", ask], env=env, check=True, capture_output=True, text=True)
        aten = aten.stdout.strip().lower()
    else:
        import torch

        env = os.environ
        aten = torch.backends.cpu.get_cpu_capability().lower()
    onednn = env.get("ONEDNN_MAX_CPU_ISA", "max").lower()
    # A cap at the processor's own tier caps nothing: oneDNN takes the same kernels as with no cap.
    if ONEDNN_LEVELS.get(onednn) == cpu_tier():
        onednn = "max"
    vendor = VENDORS.get(_cpuinfo()[0], "other")
    return f"{platform.machine()}-{vendor}-{cpu_tier()}-aten_{aten}-onednn_{onednn}"


def path_value(path: Path) -> str:
    """``path`` as a Hydra override's value, quoted: unquoted, the override grammar reads a ``(`` or ``,`` in it (a
    clone in ``~/src/swap (fork)``) as syntax."""
    # In quotes a backslash is literal except before a quote or at the end, where it is doubled.
    text = re.sub(r"(\\*)'", lambda m: m.group(1) * 2 + "\\'", str(path))
    return "'" + re.sub(r"(\\+)$", lambda m: m.group(1) * 2, text) + "'"


def _run(script: str, tmp: Path, name: str, *overrides: str, kernels: dict[str, str] | None = None) -> None:
    cmd = [sys.executable, str(REPO / script), *overrides, f"hydra.run.dir={path_value(tmp / name)}",
           f"paths.cache_dir={path_value(tmp / 'cache')}", f"paths.mlruns_dir={path_value(tmp / 'mlruns')}"]  # fmt: skip
    subprocess.run(cmd, cwd=REPO, env={**os.environ, **(kernels or {})}, check=True, capture_output=True, text=True)


def _untimed(summary: dict) -> dict:
    return {
        policy: {k: v for k, v in s.items() if k not in TIMING_KEYS} if isinstance(s, dict) else s
        for policy, s in summary.items()
        if policy != "mlflow_run_id"
    }


def evaluations(tmp: Path, checkpoint: Path, kernels: dict[str, str] | None = None) -> dict:
    """The two grid evaluations of ``checkpoint`` (one episode at a time, and batched), timings left out."""
    out = {}
    for name, extra in EVALUATIONS.items():
        _run("evaluate.py", tmp, name, f"checkpoint={path_value(checkpoint)}", *EVAL_OVERRIDES, *extra, kernels=kernels)
        out[name] = json.loads(json.dumps(_untimed(json.loads((tmp / name / "summary.json").read_text()))))
    return out


def record(tmp: Path, kernels: dict[str, str] | None = None) -> dict:
    """The fixed-seed training run's metric histories and the evaluations of its best checkpoint; ``kernels``:
    environment variables for its processes, such as ``{"ATEN_CPU_CAPABILITY": "default"}``."""
    from mlflow.tracking import MlflowClient

    _run("train.py", tmp, "train", *TRAIN_OVERRIDES, kernels=kernels)
    client = MlflowClient(f"sqlite:///{tmp / 'mlruns' / 'mlflow.db'}")
    exp = client.get_experiment_by_name("golden")
    (run,) = client.search_runs([exp.experiment_id])
    train = {
        k: [m.value for m in client.get_metric_history(run.info.run_id, k)]
        for k in sorted(run.data.metrics)
        if not k.startswith(MACHINE_METRICS)
    }
    out = {"train": train, **evaluations(tmp, tmp / "train" / "checkpoints" / "best.ckpt", kernels)}
    return json.loads(json.dumps(out))  # the same JSON round trip as a recorded file


def slim_checkpoint(src: Path, dst: Path) -> None:
    """What a planner needs of a train.py checkpoint (weights and policy spec), without the optimizer state."""
    import torch

    from src.models.spec import SPEC_KEY

    ckpt = torch.load(src, map_location="cpu", weights_only=True)
    torch.save({"state_dict": ckpt["state_dict"], SPEC_KEY: {**ckpt[SPEC_KEY], "mlflow_run_id": None}}, dst)


def main() -> None:
    p = argparse.ArgumentParser(description="Record the fixed-seed results of this machine.")
    p.add_argument("--save", action="store_true", help=f"write {EXPECTED}/<machine key>.json")
    p.add_argument("--store-checkpoint", action="store_true",
                   help="also replace the stored checkpoint and its outcomes (changes every machine's check)")  # fmt: skip
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as d:
        result = record(Path(d))
        if args.store_checkpoint:
            slim_checkpoint(Path(d) / "train" / "checkpoints" / "best.ckpt", STORED_CHECKPOINT)
            outcomes = evaluations(Path(d) / "stored", STORED_CHECKPOINT)
            STORED_OUTCOMES.write_text(json.dumps(outcomes, indent=1, sort_keys=True) + "\n")
    text = json.dumps(result, indent=1, sort_keys=True)
    if args.save:
        EXPECTED.mkdir(exist_ok=True)
        (EXPECTED / f"{machine_key()}.json").write_text(text + "\n")
        print(f"wrote {EXPECTED / (machine_key() + '.json')}")
    else:
        print(text)


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    main()
