"""A fixed-seed tiny training run and grid evaluations give the results recorded before the layout change."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.golden.record import record

EXPECTED = Path(__file__).parent / "golden" / "expected.json"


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


def test_differences_finds_a_changed_value():
    assert differences({"a": {"b": 1.0}}, {"a": {"b": 1.0, "c": 2}}) == []
    assert differences({"a": {"b": 1.0}}, {"a": {"b": 1.0000000000000002}}) == ["/a/b: 1.0 != 1.0000000000000002"]
    assert differences({"a": [1, 2]}, {}) == ["/a: missing"]


@pytest.mark.slow
def test_fixed_seed_results_are_bit_identical(tmp_path):
    got = json.loads(json.dumps(record(tmp_path)))  # the same JSON round trip as the recorded file
    assert differences(json.loads(EXPECTED.read_text()), got) == []
