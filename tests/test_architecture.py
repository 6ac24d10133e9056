"""The layout keeps its promises: one-way layers, no cycles, no private names across modules, no import side effects."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO

PROJECT_CODE = [*sorted((REPO / "src").rglob("*.py")), *sorted((REPO / "bench").rglob("*.py")),
                REPO / "train.py", REPO / "evaluate.py", REPO / "figures.py"]  # fmt: skip


def test_import_contracts_hold():
    """pyproject.toml's import-linter contracts: the layers, config and tracking free of the project, no cycles."""
    proc = subprocess.run([str(Path(sys.executable).parent / "lint-imports")], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert "4 kept, 0 broken" in proc.stdout


def test_no_utils_package():
    assert not (REPO / "src" / "utils").exists()


def _private_imports(source: str) -> list[str]:
    """``from src... import _name`` statements: a private name used outside its module."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith(("src", "bench")):
            found += [f"from {node.module} import {a.name}" for a in node.names if a.name.startswith("_")]
    return found


def test_no_private_name_is_imported_across_modules():
    hits = {str(p.relative_to(REPO)): _private_imports(p.read_text()) for p in PROJECT_CODE}
    assert {path: found for path, found in hits.items() if found} == {}


def test_private_import_check_sees_one():
    assert _private_imports("from src.task.world import _hidden, OK\nfrom numpy import _x\n") == [
        "from src.task.world import _hidden"
    ]


def test_importing_the_package_has_no_side_effects():
    """Importing every module registers no resolver and touches no logger; the entry points do that."""
    code = """
import importlib, logging, pkgutil, sys
from omegaconf import OmegaConf
import src
before = (list(logging.getLogger().filters), list(logging.getLogger().handlers))
names = [m.name for m in pkgutil.walk_packages(src.__path__, "src.")]
for name in names:
    importlib.import_module(name)
assert not OmegaConf.has_resolver("repo_root"), "a module registered the resolver at import"
assert (list(logging.getLogger().filters), list(logging.getLogger().handlers)) == before, "root logger changed"
print(len(names))
"""
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert int(proc.stdout.split()[-1]) > 30
