"""A Hydra app whose job does what ``+x`` says (``ok``, ``raise`` or ``die``), for the processes launcher's tests."""

import os
import signal

import hydra
from omegaconf import DictConfig


@hydra.main(version_base="1.3", config_path=None, config_name=None)
def main(cfg: DictConfig) -> str:
    if cfg.x == "raise":
        raise ValueError("this job was asked to raise")
    if cfg.x == "die":
        os.kill(os.getpid(), signal.SIGKILL)
    return "done"


if __name__ == "__main__":
    main()
