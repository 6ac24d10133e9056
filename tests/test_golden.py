"""Fixed-seed results, checked where each holds (tests/golden/record.py): bit for bit against this machine's own
record, exactly for the stored checkpoint's episode outcomes on any machine, and to a measured tolerance for the
training metrics on any machine."""

from __future__ import annotations

import json
import math
import os

import pytest

from tests.golden.record import (
    EXPECTED,
    STORED_CHECKPOINT,
    STORED_OUTCOMES,
    TRAINING_TOLERANCE,
    evaluations,
    machine_key,
    record,
)


def differences(expected, got, path: str = "") -> list[str]:
    """Where ``got`` departs from ``expected``: a missing key or a different value. Keys added since the
    recording (new summary fields) are allowed; every recorded value must be equal to the bit."""
    if isinstance(expected, dict):
        if not isinstance(got, dict):
            return [f"{path}: expected a dict, got {got!r}"]
        out = []
        for k, v in expected.items():
            out += [f"{path}/{k}: missing"] if k not in got else differences(v, got[k], f"{path}/{k}")
        return out
    return [] if expected == got else [f"{path}: {expected!r} != {got!r}"]


def final_val_departures(expected: dict, got: dict, tolerance: dict[str, float]) -> list[str]:
    """The final-epoch metrics named in ``tolerance`` of ``got`` further than their tolerance from ``expected``'s."""
    out = []
    for key, tol in tolerance.items():
        a, b = expected["train"][key][-1], got["train"][key][-1]
        if not math.isfinite(b) or abs(a - b) > tol:
            out.append(f"{key}: {a} vs {b}")
    return out


def test_differences_finds_a_changed_value():
    assert differences({"a": {"b": 1.0}}, {"a": {"b": 1.0, "c": 2}}) == []
    assert differences({"a": {"b": 1.0}}, {"a": {"b": 1.0000000000000002}}) == ["/a/b: 1.0 != 1.0000000000000002"]
    assert differences({"a": [1, 2]}, {}) == ["/a: missing"]


def test_final_val_departures_sees_a_drift():
    rec = {"train": {"val/loss": [2.0, 1.0], "train/loss": [3.0, 9.0]}}
    tol = {"val/loss": 0.05}
    assert final_val_departures(rec, {"train": {"val/loss": [0.0, 1.04], "train/loss": [0.0, 0.0]}}, tol) == []
    assert final_val_departures(rec, {"train": {"val/loss": [2.0, 1.06]}}, tol) == ["val/loss: 1.0 vs 1.06"]
    assert final_val_departures(rec, {"train": {"val/loss": [2.0, float("nan")]}}, tol) == ["val/loss: 1.0 vs nan"]


def _kernel_settings() -> list:
    """This machine's own kernels, and with SWAP_GOLDEN_PORTABLE=1 (CI) also ATen's portable ones, which round as
    another processor does (docs/reproducibility.md). One test worker takes all of a setting's tests, so that its
    fixed-seed run is made once."""
    settings = [("native", {})]
    if os.environ.get("SWAP_GOLDEN_PORTABLE"):
        settings.append(("aten_default", {"ATEN_CPU_CAPABILITY": "default"}))
    return [pytest.param(env, id=name, marks=pytest.mark.xdist_group(f"golden-{name}")) for name, env in settings]


@pytest.fixture(scope="module", params=_kernel_settings())
def kernels(request) -> dict[str, str]:
    return request.param


@pytest.fixture(scope="module")
def fixed_seed_run(tmp_path_factory, kernels) -> dict:
    return record(tmp_path_factory.mktemp("golden"), kernels)


@pytest.mark.slow
def test_fixed_seed_results_are_bit_identical_to_this_machines_record(fixed_seed_run, kernels):
    key = machine_key(kernels)
    path = EXPECTED / f"{key}.json"
    if not path.exists():
        known = sorted(p.stem for p in EXPECTED.glob("*.json"))
        pytest.skip(f"no record for this machine ({key}; recorded: {known}); "
                    "`python -m tests.golden.record --save` on the commit before a change makes one")  # fmt: skip
    assert differences(json.loads(path.read_text()), fixed_seed_run) == []


@pytest.mark.slow
def test_fixed_seed_training_stays_within_the_measured_tolerance_of_every_record(fixed_seed_run):
    records = sorted(EXPECTED.glob("*.json"))
    assert records, "no golden record"
    for path in records:
        assert final_val_departures(json.loads(path.read_text()), fixed_seed_run, TRAINING_TOLERANCE) == [], path.stem


@pytest.mark.slow
def test_the_stored_checkpoint_gives_identical_episode_outcomes_on_any_machine(tmp_path, kernels, seed_store):
    seed_store(tmp_path / "mlruns")  # the outcomes do not depend on the store: MLflow's migrations are not run again
    outcomes = evaluations(tmp_path, STORED_CHECKPOINT, kernels)
    assert differences(json.loads(STORED_OUTCOMES.read_text()), outcomes) == []
