"""pyproject.toml, requirements.lock, this environment and the code's imports agree: one list of direct
dependencies (pyproject), one set of pins (the lock, what `make` installs)."""

from __future__ import annotations

import ast
import sys
import tomllib
from importlib import metadata

from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.utils import canonicalize_name

from tests.helpers import REPO

LOCK = REPO / "requirements.lock"
# The code a user runs; bench/ and scripts/ also use the paper's Keras stack (make keras-venv).
RUNTIME_CODE = ["src", "hydra_plugins", "train.py", "evaluate.py", "figures.py"]
PROJECT_MODULES = {"src", "tests", "train", "evaluate", "figures", "bench", "hydra_plugins"}


def _pins() -> dict[str, str]:
    pins = {}
    for line in LOCK.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, version = line.split("==")
            pins[canonicalize_name(name)] = version
    return pins


def _declared() -> dict[str, list[Requirement]]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    groups = {"": project["dependencies"], **project["optional-dependencies"]}
    return {group: [Requirement(r) for r in reqs] for group, reqs in groups.items()}


def test_every_declared_dependency_is_pinned_in_the_lock_within_its_range():
    pins = _pins()
    for group, reqs in _declared().items():
        for req in reqs:
            name = canonicalize_name(req.name)
            assert name in pins, f"{req} ({group or 'runtime'}) is not pinned in {LOCK.name}"
            assert req.specifier.contains(pins[name], prereleases=True), f"{req}: the lock pins {pins[name]}"
            for extra in req.extras:  # psycopg[binary] installs psycopg-binary
                assert canonicalize_name(f"{req.name}-{extra}") in pins, f"{req}: its {extra} package is not pinned"


def test_this_environment_is_the_lock():
    wrong = {}
    for name, version in _pins().items():
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            installed = None
        if installed is None or not SpecifierSet(f"=={version}").contains(installed, prereleases=True):
            wrong[name] = (version, installed)
    assert not wrong, f"pinned vs installed: {wrong}; run make (it installs from {LOCK.name})"


def test_every_third_party_import_of_the_runtime_code_is_a_declared_dependency():
    providers = metadata.packages_distributions()
    declared = {canonicalize_name(r.name) for reqs in _declared().values() for r in reqs}
    undeclared = {}
    for root in RUNTIME_CODE:
        path = REPO / root
        for file in [path] if path.is_file() else sorted(path.rglob("*.py")):
            for node in ast.walk(ast.parse(file.read_text())):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for top in {n.split(".")[0] for n in names} - PROJECT_MODULES - set(sys.stdlib_module_names):
                    if not {canonicalize_name(d) for d in providers.get(top, [])} & declared:
                        undeclared.setdefault(top, str(file.relative_to(REPO)))
    assert not undeclared, f"imported but not in pyproject.toml's dependencies: {undeclared}"
