"""A Hydra app whose job returns ``+x`` as the value to optimise, or dies (SIGKILL) when its job number is the
``SWAP_TEST_DIE_JOB`` environment variable: for the Optuna sweeper's tests."""

import os
import signal

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig


@hydra.main(version_base="1.3", config_path=None, config_name=None)
def main(cfg: DictConfig) -> float:
    if str(HydraConfig.get().job.num) == os.environ.get("SWAP_TEST_DIE_JOB"):
        os.kill(os.getpid(), signal.SIGKILL)
    return float(cfg.x)


if __name__ == "__main__":
    main()
