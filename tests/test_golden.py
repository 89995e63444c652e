"""The simulator and renderer reproduce their recorded golden traces bit for bit."""

from __future__ import annotations

import json

import pytest
from golden_traces import FIXTURE, _render_cases, _sim_cases, _sim_record, first_difference

GOLDEN = json.loads(FIXTURE.read_text())
SIM = _sim_cases()
RENDER = _render_cases()


def test_fixture_covers_every_case():
    assert set(GOLDEN) == set(SIM) | set(RENDER)


@pytest.mark.parametrize("name", sorted(SIM))
def test_simulator_trace_is_unchanged(name):
    got = json.loads(json.dumps(_sim_record(SIM[name]())))
    assert got == GOLDEN[name], first_difference(GOLDEN[name], got, name)


@pytest.mark.parametrize("name", sorted(RENDER))
def test_renderer_output_is_unchanged(name):
    got = json.loads(json.dumps(RENDER[name]()))
    assert got == GOLDEN[name], first_difference(GOLDEN[name], got, name)
