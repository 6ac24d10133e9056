"""The layout keeps its promises: one-way layers, no cycles, no private names across modules, no import side effects."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import REPO

PROJECT_CODE = [
    *sorted((REPO / "src").rglob("*.py")),
    *sorted((REPO / "bench").rglob("*.py")),
    REPO / "train.py",
    REPO / "evaluate.py",
    REPO / "figures.py",
]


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


@pytest.mark.slow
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


# Libraries whose private names (a leading underscore anywhere in the dotted path) the project must not use:
# such names change without notice between releases.
GUARDED = ("torch", "lightning", "pytorch_lightning", "mlflow")
# Lightning's loop internals: public-looking names whose meaning is the trainer's implementation.
LOOP_INTERNALS = {"fit_loop", "epoch_loop", "optim_step_progress", "manual_optimization"}


def _private_library_uses(source: str) -> list[str]:
    """``ctypes`` imports, and private names of `GUARDED` libraries: in an import (``torch._C``, ``from torch
    import _x``), in an attribute chain on an imported name (``torch._foreach_add_``, ``L.trainer._x``), or
    read by ``getattr(obj, "_name")`` from an object of theirs (a private attribute by string)."""
    tree = ast.parse(source)
    aliases: dict[str, str] = {}  # local name -> the module it is bound to
    found = []

    def private(dotted: str) -> bool:
        return any(part.startswith("_") and not part.startswith("__") for part in dotted.split("."))

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "ctypes":
                    found.append(f"import {a.name}")
                if a.name.split(".")[0] in GUARDED:
                    aliases[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
                    if private(a.name):
                        found.append(f"import {a.name}")
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            root = node.module.split(".")[0]
            if root == "ctypes":
                found.append(f"from {node.module} import ...")
            if root in GUARDED:
                for a in node.names:
                    if private(f"{node.module}.{a.name}"):
                        found.append(f"from {node.module} import {a.name}")
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr in LOOP_INTERNALS:
            found.append(f"Lightning loop internals: .{node.attr}")
        if (isinstance(node, ast.Compare) and isinstance(node.left, ast.Call) and isinstance(node.left.func, ast.Name)
                and node.left.func.id == "type" and any(isinstance(op, ast.Is | ast.IsNot) for op in node.ops)
                and any(_root_name(c) in aliases for c in node.comparators)):  # fmt: skip
            found.append(f"exact-type check against {ast.unparse(node.comparators[0])}")
        if isinstance(node, ast.Attribute):
            chain, inner = [node.attr], node.value
            while isinstance(inner, ast.Attribute):
                chain.append(inner.attr)
                inner = inner.value
            if isinstance(inner, ast.Name) and inner.id in aliases:
                dotted = ".".join([aliases[inner.id], *reversed(chain)])
                if private(dotted):
                    found.append(dotted)
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in ("getattr", "hasattr")
            and len(node.args) >= 2
            and isinstance(node.args[1], ast.Constant)
            and isinstance(node.args[1].value, str)
            and private(node.args[1].value)
            and _root_name(node.args[0]) in aliases
        ):
            found.append(f"{node.func.id}(..., {node.args[1].value!r})")
    return sorted(set(found))


def _root_name(node: ast.expr) -> str | None:
    while isinstance(node, ast.Attribute):
        node = node.value
    return node.id if isinstance(node, ast.Name) else None


def test_no_ctypes_and_no_private_torch_lightning_or_mlflow_names():
    hits = {str(p.relative_to(REPO)): _private_library_uses(p.read_text()) for p in PROJECT_CODE}
    assert {path: found for path, found in hits.items() if found} == {}


def test_private_library_check_sees_each_kind():
    source = """
import ctypes
import torch
import lightning as L
from torch import _foreach_add_
from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore
torch._fused_adam_(1)
x = L.pytorch.trainer.fit_loop._results
y = torch.optim.Adam.step.__wrapped__
getattr(SqlAlchemyStore, "_engine_map", {})
getattr(my_function, "_marker", False)
from lightning.pytorch.strategies import SingleDeviceStrategy
ok = type(trainer.strategy) is not SingleDeviceStrategy
progress = trainer.fit_loop.epoch_loop
torch.nn.LSTM(1, 2)
type(x) is int
"""
    assert _private_library_uses(source) == [
        "Lightning loop internals: .epoch_loop",
        "Lightning loop internals: .fit_loop",
        "exact-type check against SingleDeviceStrategy",
        "from torch import _foreach_add_",
        "getattr(..., '_engine_map')",
        "import ctypes",
        "lightning.pytorch.trainer.fit_loop._results",
        "torch._fused_adam_",
    ]
