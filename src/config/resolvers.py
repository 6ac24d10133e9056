"""OmegaConf resolvers the configs use. Both entry points (and tests, bench, figures) call `register_resolvers`."""

from __future__ import annotations

from omegaconf import OmegaConf

from src import REPO_ROOT


def register_resolvers() -> None:
    """``${repo_root:}``: the absolute path of this checkout, wherever the command runs from. Idempotent."""
    if not OmegaConf.has_resolver("repo_root"):
        OmegaConf.register_new_resolver("repo_root", lambda: str(REPO_ROOT))
