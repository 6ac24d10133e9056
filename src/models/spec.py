"""What a training checkpoint carries to rebuild its policy: the spec's key, its format, and its writer.

Free of Lightning and torch, so that loading a policy (`src.policies.checkpoint`) imports neither the trainer
nor the training module.
"""

from __future__ import annotations

# The checkpoint entry that rebuilds the policy; "planner" in checkpoints written before it was renamed.
SPEC_KEY = "policy_spec"
LEGACY_SPEC_KEY = "planner"
# Raised when the spec's layout changes; a reader refuses a checkpoint of a newer format than its own. Format 2
# adds ``task`` (a permute task's checkpoint; the swap's spec is format 1's).
CHECKPOINT_FORMAT = 2


def make_spec(
    encoder_config: dict | None,
    net_config: dict | None,
    mlflow_run_id: str | None,
    failures: dict | None = None,
    task: dict | None = None,
) -> dict:
    """The spec written into every checkpoint: the encoder and network configs, the training run (which lets
    evaluate.py link its runs to the training run), where known the failure model of its training data
    (`FailureModel.settings`: what ``eval/failures=train`` evaluates with; absent in older checkpoints, whose
    data all came from the paper's model) and, for a task other than the swap, the task (`TaskSpec.settings`)."""
    spec = {"format": 2 if task else 1, "encoder": encoder_config, "net": net_config, "mlflow_run_id": mlflow_run_id}
    if failures is not None:
        spec["failures"] = failures
    if task:
        spec["task"] = task
    return spec


def format_problem(spec: dict) -> str | None:
    """Why this spec's format cannot be read here, or None when it can (specs older than the field are format 1)."""
    fmt = spec.get("format", 1)
    if isinstance(fmt, bool) or not isinstance(fmt, int) or fmt < 1:
        return f"its policy spec has format {fmt!r}; formats 1..{CHECKPOINT_FORMAT} are allowed"
    if fmt > CHECKPOINT_FORMAT:
        return (
            f"it was written in checkpoint format {fmt}, newer than this code reads (1..{CHECKPOINT_FORMAT}); "
            "update this checkout to evaluate it"
        )
    return None
