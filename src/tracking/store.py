"""The MLflow store and experiment, and what every run records about itself. Imports nothing from the project
but its root (the checkout's path, for the git commit)."""

from __future__ import annotations

import importlib.metadata
import platform
import subprocess
import sys
from pathlib import Path

from src import REPO_ROOT

# Packages whose versions every run logs (as tags ``version.<name>``).
VERSIONED_PACKAGES = ("torch", "lightning", "mlflow", "hydra-core", "omegaconf", "numpy", "robosuite", "mujoco")


def package_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in VERSIONED_PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def git_commit() -> tuple[str, bool]:
    """(commit sha or "unknown", whether the work tree has uncommitted changes)."""
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = bool(
            subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=REPO_ROOT, capture_output=True, text=True, check=True,
            ).stdout.strip()
        )  # fmt: skip
        return sha, dirty
    except (OSError, subprocess.CalledProcessError):
        return "unknown", False


def run_tags() -> dict[str, str]:
    """Tags every run (training or evaluation) carries: versions, git commit, command line."""
    sha, dirty = git_commit()
    tags = {f"version.{k}": v for k, v in package_versions().items()}
    tags["mlflow.source.git.commit"] = sha
    tags["git.dirty"] = str(dirty).lower()
    tags["command"] = " ".join(sys.argv)
    return tags


def ensure_experiment(tracking_uri: str, experiment_name: str, artifact_location: str | None) -> str:
    """Create the store and the experiment if needed; return the experiment id.

    Called in the parent process before any job starts, since parallel jobs creating a fresh
    sqlite store race each other.
    """
    import mlflow
    from mlflow.tracking import MlflowClient

    if tracking_uri.startswith("sqlite:///"):
        Path(tracking_uri.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    client = MlflowClient(tracking_uri=tracking_uri)
    exp = client.get_experiment_by_name(experiment_name)
    if exp is not None:
        return exp.experiment_id
    try:
        location = None
        if artifact_location:
            location = Path(artifact_location).resolve().as_uri()
        return client.create_experiment(experiment_name, artifact_location=location)
    except mlflow.exceptions.MlflowException:
        # Another process created it between our lookup and create.
        exp = client.get_experiment_by_name(experiment_name)
        if exp is None:
            raise
        return exp.experiment_id
