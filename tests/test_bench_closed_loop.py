"""benchmarks/bench_closed_loop.py: argument checks (driving itself is covered by test_closed_loop.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_closed_loop.py"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_closed_loop", _PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("flag, value", [("--confidence-floor", "1.5"), ("--slow-factor", "-0.1")])
def test_bad_decision_rule_exits_2_naming_the_flags(tmp_path, capsys, flag, value):
    assert _bench().main([str(tmp_path), flag, value]) == 2
    err = capsys.readouterr().err
    assert "--confidence-floor / --slow-factor" in err and ("confidence_floor" in err or "slow_factor" in err)


def test_good_decision_rule_reaches_the_run_folder_check(tmp_path, capsys):
    assert _bench().main([str(tmp_path), "--confidence-floor", "0.6", "--slow-factor", "0.5"]) == 2
    assert "needs policy.pt and metrics.json" in capsys.readouterr().err
