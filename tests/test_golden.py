"""The simulator and renderer reproduce their recorded golden traces bit for bit (per platform:
see ``tests/golden_traces.py``)."""

from __future__ import annotations

import json

import pytest
from golden_traces import (_render_cases, _sim_cases, _sim_record, golden_difference, load_records,
                           platform_signature, portable_difference)

RECORDS = load_records()
SIGNATURE = platform_signature()
SIM = _sim_cases()
RENDER = _render_cases()


def test_fixture_covers_every_case():
    assert RECORDS, "the fixture holds no platform record"
    for record in RECORDS:
        assert set(record["cases"]) == set(SIM) | set(RENDER), record["platform"]


@pytest.mark.parametrize("name", sorted(SIM))
def test_simulator_trace_is_unchanged(name):
    got = json.loads(json.dumps(_sim_record(SIM[name]())))
    diff = golden_difference(RECORDS, name, got, SIGNATURE)
    assert diff is None, diff


@pytest.mark.parametrize("name", sorted(RENDER))
def test_renderer_output_is_unchanged(name):
    got = json.loads(json.dumps(RENDER[name]()))
    diff = golden_difference(RECORDS, name, got, SIGNATURE)
    assert diff is None, diff


def test_matching_rules():
    """Own record: exact; no own record: some record exactly or its portable part (float digests
    skipped, floats within 1e-9 relative); integer outcomes always exact."""
    want = {"labels": [0, 2], "poses": "aaaa", "mean": 1.0, "trace_sample": [[0.5, 1.0]]}
    rounding = {"labels": [0, 2], "poses": "bbbb", "mean": 1.0 + 1e-12, "trace_sample": [[0.5, 1.0 + 1e-13]]}
    records = [{"platform": "A", "cases": {"c": want}}]
    assert golden_difference(records, "c", want, "A") is None
    assert golden_difference(records, "c", rounding, "A") is not None  # own platform: bit for bit
    assert golden_difference(records, "c", rounding, "B") is None  # another platform: last bits may differ
    assert golden_difference(records, "c", {**rounding, "labels": [0, 1]}, "B") is not None
    assert golden_difference(records, "c", {**rounding, "mean": 1.001}, "B") is not None
    assert portable_difference({"x_proj": "a", "n": 3}, {"x_proj": "b", "n": 3}) is None
    assert portable_difference({"n": 3}, {"n": 4}) is not None
