"""train.py checkpoints as policies: where to find one (a path or ``runs:/<id>``), and what it must hold."""

from __future__ import annotations

import re
from pathlib import Path

import torch

from src.data.encoding import Encoder, encoder_from_config
from src.models.networks import RecurrentNet, SetRecurrentNet
from src.models.spec import LEGACY_SPEC_KEY, SPEC_KEY, format_problem
from src.policies.checkpoint_path import CheckpointError, local_checkpoint


def resolve_checkpoint(ref: str | Path, tracking_uri: str | None = None) -> Path:
    """A local ``.ckpt`` path; ``runs:/<run_id>`` (or ``runs:/<run name>``, its newest finished training run): that
    run's ``checkpoints/best*.ckpt``; or a registered model,
    ``models:/<name>/<version>`` or ``models:/<name>@<alias>``: the checkpoint inside it. Fetched from MLflow."""
    if isinstance(ref, str) and ref.startswith("models:/"):
        path = download_registered_model(ref, tracking_uri)
        found = sorted(path.glob("artifacts/*.ckpt")) or sorted(path.rglob("*.ckpt"))
        if not found:
            raise CheckpointError(f"{ref!r}: the model holds no .ckpt; was it logged by train.py?")
        return found[0]
    if isinstance(ref, str) and ref.startswith("runs:/"):
        import mlflow

        run_id = ref.removeprefix("runs:/").strip("/").split("/")[0]
        if not RUN_ID.fullmatch(run_id):  # a run's name: its newest finished training run
            run_id = _run_named(run_id, tracking_uri)
        try:
            stage = mlflow.MlflowClient(tracking_uri).get_run(run_id).info.lifecycle_stage
        except Exception as exc:  # MLflow raises several types for an unknown run or store
            raise CheckpointError(f"{ref!r}: no such run in the store ({exc})") from exc
        if stage == "deleted":
            raise CheckpointError(
                f"{ref!r}: that run is deleted; restore it (`mlflow runs restore`) or pass another run"
            )
        try:
            path = mlflow.artifacts.download_artifacts(
                run_id=run_id, artifact_path="checkpoints", tracking_uri=tracking_uri
            )
        except Exception as exc:  # MLflow raises several types for an unknown run or store
            raise CheckpointError(f"{ref!r}: no checkpoints artifact for that run ({exc})") from exc
        found = sorted(Path(path).glob("best*.ckpt"))
        if not found:
            raise CheckpointError(f"{ref!r}: the run has no best*.ckpt artifact")
        return found[0]
    return local_checkpoint(ref)


# An MLflow run id; anything else after runs:/ is a run's name (``logger.run_name``, e.g. robust-seed0).
RUN_ID = re.compile(r"[0-9a-f]{32}")


def _run_named(name: str, tracking_uri: str | None) -> str:
    """The id of the newest FINISHED training run called ``name`` in any experiment of the store."""
    import mlflow

    client = mlflow.MlflowClient(tracking_uri)
    try:
        experiments = [e.experiment_id for e in client.search_experiments()]
        found = client.search_runs(
            experiments,
            f"tags.`mlflow.runName` = '{name}' and attributes.status = 'FINISHED'",
            order_by=["attributes.start_time DESC"],
        )
    except Exception as exc:  # MLflow raises several types for a store it cannot read
        raise CheckpointError(f"runs:/{name}: the store could not be searched ({exc})") from exc
    found = [r for r in found if r.data.tags.get("run_type") != "eval"]
    if not found:
        raise CheckpointError(f"runs:/{name}: no FINISHED training run named {name!r} in the store")
    return found[0].info.run_id


def download_registered_model(ref: str, tracking_uri: str | None) -> Path:
    """The files of ``models:/<name>/<version>`` or ``models:/<name>@<alias>``, resolved through a client bound
    to ``tracking_uri`` for both tracking and registry (MLflow's own models:/ path would consult the process's
    default registry, and create ``./mlflow.db`` for it)."""
    import mlflow
    from mlflow.tracking import MlflowClient

    body = ref.removeprefix("models:/").strip("/")
    try:
        client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
        if "@" in body:
            name, alias = body.split("@", 1)
            version = client.get_model_version_by_alias(name, alias)
        else:
            name, _, number = body.partition("/")
            version = client.get_model_version(name, number)
        # MLflow 3 versions point at a logged model ("models:/m-<id>"); fetch its files from its own location,
        # since MLflow's models:/ path would consult the process's default store instead of this one.
        model_id = getattr(version, "model_id", None) or (
            version.source.removeprefix("models:/") if str(version.source).startswith("models:/m-") else None
        )
        location = client.get_logged_model(model_id).artifact_location if model_id else version.source
        return Path(mlflow.artifacts.download_artifacts(artifact_uri=location, tracking_uri=tracking_uri))
    except Exception as exc:  # MLflow raises several types for an unknown model, version or alias
        raise CheckpointError(f"{ref!r}: no such registered model version in the store ({exc})") from exc


def load_checkpoint(path: str | Path) -> dict:
    """The checkpoint dict, or a `CheckpointError` saying why it cannot be a planner checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist or is not a file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch.load raises anything from KeyError to UnpicklingError on a foreign file
        raise CheckpointError(
            f"checkpoint {str(path)!r} could not be read (truncated or not a torch file): {type(exc).__name__}"
        ) from exc
    if isinstance(ckpt, dict) and SPEC_KEY not in ckpt and LEGACY_SPEC_KEY in ckpt:
        ckpt[SPEC_KEY] = ckpt.pop(LEGACY_SPEC_KEY)
    if not isinstance(ckpt, dict) or SPEC_KEY not in ckpt or "state_dict" not in ckpt:
        raise CheckpointError(f"checkpoint {str(path)!r} is not a planner checkpoint from train.py (no policy spec)")
    spec = ckpt[SPEC_KEY]
    if not isinstance(spec, dict) or not {"encoder", "net"} <= set(spec):
        raise CheckpointError(f"checkpoint {str(path)!r} has an incomplete policy spec; retrain with train.py")
    problem = format_problem(spec)
    if problem:
        raise CheckpointError(f"checkpoint {str(path)!r} cannot be read: {problem}")
    return ckpt


def policy_spec(ckpt: dict) -> dict:
    """What the checkpoint says about its policy: encoder and net configs, the training run id."""
    return ckpt[SPEC_KEY]


# The networks a checkpoint's net config may name (its ``target``), by class name.
NETWORKS = {cls.__name__: cls for cls in (RecurrentNet, SetRecurrentNet)}


def net_from_checkpoint(ckpt: dict) -> tuple[RecurrentNet | SetRecurrentNet, Encoder]:
    spec = policy_spec(ckpt)
    net_kwargs = {k: v for k, v in spec["net"].items() if k not in ("target", "_target_")}
    target = str(spec["net"].get("target") or spec["net"].get("_target_") or "RecurrentNet").rsplit(".", 1)[-1]
    if target not in NETWORKS:
        raise CheckpointError(f"checkpoint's network {target!r} is not one of {sorted(NETWORKS)}")
    try:
        net = NETWORKS[target](**net_kwargs)
    except TypeError as exc:
        raise CheckpointError(f"checkpoint's network config does not build a {target}: {exc}") from exc
    state = {k.removeprefix("net."): v for k, v in ckpt["state_dict"].items() if k.startswith("net.")}
    try:
        net.load_state_dict(state)
    except RuntimeError as exc:
        raise CheckpointError(f"checkpoint weights do not match its network config: {exc}") from exc
    return net.eval(), encoder_from_config(spec["encoder"])
