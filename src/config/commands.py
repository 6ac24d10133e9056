"""An entry point's ``@hydra.main`` function, run so that a user's override Hydra cannot apply is one line.

Hydra reports a key the config does not have (``trainer.max_epoch=3``) or an override it cannot parse in five to
seven lines and exit status 1. `run_hydra_main` asks Hydra to raise them instead (``HYDRA_FULL_ERROR``, Hydra's
documented switch) and prints one line, exit status 2, naming the key and the nearest key the config has. The
config is composed again only on that error path, so a correct command starts as fast as before.
"""

from __future__ import annotations

import difflib
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path

from src.config.errors import EXIT_CONFIG_ERROR

_UNKNOWN_KEY = re.compile(r"Could not override '([^']+)'")


def run_hydra_main(main: Callable[[], object], argv: list[str], conf_dir: Path, config_name: str) -> None:
    from hydra.errors import ConfigCompositionException, OverrideParseException

    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra raises what it would print; the lines below say it in one
    try:
        main()
    except OverrideParseException as exc:
        given = getattr(exc, "override", None) or "an override"
        _exit(
            f"{given} is not allowed: {str(exc).splitlines()[0]} (an override is key=value, e.g. trainer.max_epochs=3)"
        )
    except ConfigCompositionException as exc:
        found = _UNKNOWN_KEY.search(str(exc))
        if found is None:
            _exit(" ".join(str(exc).split()))
        key = found.group(1)
        given = next((a for a in argv if a.split("=", 1)[0].lstrip("+~") == key), key)
        near = nearest_key(key, [a for a in argv if a != given], conf_dir, config_name)
        hint = f"; did you mean {near}?" if near else f"; `python {Path(sys.argv[0]).name} --cfg job` lists the keys"
        _exit(f"{given} is not allowed: the config has no key {key}{hint} (+{key}=... would add it)")


def nearest_key(key: str, overrides: list[str], conf_dir: Path, config_name: str) -> str | None:
    """The config's key closest to ``key`` (among those under the same parent when there are any)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    usable = [o for o in overrides if "=" in o and not o.startswith(("-", "hydra.", "hydra/"))]
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(version_base="1.3", config_dir=str(conf_dir)):
            cfg = compose(config_name=config_name, overrides=usable)
    except Exception:  # another override is wrong too: no suggestion rather than a second error
        return None

    def keys(node: dict, prefix: str = "") -> list[str]:
        out = []
        for k, v in node.items():
            out.append(f"{prefix}{k}")
            if isinstance(v, dict):
                out += keys(v, f"{prefix}{k}.")
        return out

    every = keys(OmegaConf.to_container(cfg, resolve=False))
    parent = key.rsplit(".", 1)[0] + "." if "." in key else ""
    siblings = [k for k in every if k.startswith(parent) and k.count(".") == key.count(".")] if parent else every
    match = difflib.get_close_matches(key, siblings or every, n=1, cutoff=0.6)
    return match[0] if match else None


def _exit(line: str) -> None:
    print(f"error: {line}", file=sys.stderr)
    sys.exit(EXIT_CONFIG_ERROR)
