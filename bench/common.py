"""What every bench group shares: the row recorder, the machine line, and config composition."""

from __future__ import annotations

import os
import platform
from dataclasses import dataclass
from pathlib import Path

import torch

from src import REPO_ROOT


@dataclass(frozen=True)
class Row:
    group: str
    measure: str
    value: str
    note: str = ""


class Recorder:
    """Collects one bench group's rows (and prints each as it comes); a row outside ``groups`` is a bug."""

    def __init__(self, groups: tuple[str, ...]):
        self.groups, self.rows = groups, []

    def __call__(self, group: str, measure: str, value: str, note: str = "") -> None:
        if group not in self.groups:
            raise ValueError(f"row group {group!r} is not one of this bench's {self.groups}")
        self.rows.append(Row(group, measure, value, note))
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
    return (
        f"{cpu}; {os.cpu_count()} cores; Python {platform.python_version()}; torch {torch.__version__}; "
        f"load average at start {load:.2f}"
    )


def compose(overrides: list[str]):
    """The training config as train.py composes it, with outputs under outputs/bench."""
    from hydra import compose as hcompose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import open_dict

    from src.config.resolvers import register_resolvers

    register_resolvers()
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(REPO_ROOT / "conf")):
        cfg = hcompose(config_name="train", overrides=overrides)
    with open_dict(cfg):
        cfg.paths.output_dir = str(REPO_ROOT / "outputs" / "bench")
    return cfg
