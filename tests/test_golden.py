"""A fixed-seed tiny training run and grid evaluations give the results recorded before the layout change."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.golden.record import record

EXPECTED = Path(__file__).parent / "golden" / "expected.json"


@pytest.mark.slow
def test_fixed_seed_results_are_bit_identical(tmp_path):
    expected = json.loads(EXPECTED.read_text())
    got = json.loads(json.dumps(record(tmp_path)))  # the same JSON round trip as the recorded file
    for section in expected:
        assert got[section] == expected[section], section
