"""benchmarks/bench_closed_loop.py: argument checks (driving itself is covered by test_closed_loop.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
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


class _Member:
    """A fake SPN policy: fixed probabilities (1, 3) and log P(frame) (1,)."""

    has_evidence, metadata = True, {}

    def __init__(self, probs, log_px):
        self.probs, self.log_px = np.array([probs], np.float32), np.array([log_px], np.float32)

    def answer(self, frames, poses, evidence):
        return self.probs, (self.log_px if evidence else None)


def test_ensemble_joint_weights_members_by_their_evidence():
    bench = _bench()
    a, b = _Member([0.8, 0.1, 0.1], -100.0), _Member([0.1, 0.1, 0.8], -100.0 + np.log(3.0))
    probs, log_px = bench.EnsemblePolicy([a, b], "joint").answer(None, np.zeros((1, 3)), True)
    # P(k | x) = 1/4, 3/4: 0.25 * a + 0.75 * b
    np.testing.assert_allclose(probs[0], [0.275, 0.1, 0.625], rtol=1e-5)
    np.testing.assert_allclose(log_px[0], np.log((np.exp(-100.0) + 3 * np.exp(-100.0)) / 2), rtol=1e-6)
    # far apart evidence: the sum node follows the member that explains the frame
    far = bench.EnsemblePolicy([a, _Member([0.1, 0.1, 0.8], -10.0)], "joint")
    np.testing.assert_allclose(far(None, np.zeros((1, 3)))[0], [0.1, 0.1, 0.8], atol=1e-6)


def test_ensemble_mean_ignores_evidence_and_bad_rules_are_refused():
    bench = _bench()
    a, b = _Member([0.8, 0.1, 0.1], -100.0), _Member([0.2, 0.2, 0.6], -1.0)
    np.testing.assert_allclose(bench.EnsemblePolicy([a, b], "mean")(None, None)[0], [0.5, 0.15, 0.35], rtol=1e-6)
    with pytest.raises(ValueError, match="ensemble-rule"):
        bench.EnsemblePolicy([a, b], "max")
    with pytest.raises(ValueError, match="at least two"):
        bench.EnsemblePolicy([a], "mean")


def test_ensemble_member_without_a_run_folder_exits_2_naming_it(tmp_path, capsys):
    (tmp_path / "policy.pt").write_bytes(b"")
    (tmp_path / "metrics.json").write_text('{"ms_per_frame": 0.25}')
    assert _bench().main([str(tmp_path), "--ensemble", str(tmp_path / "missing")]) == 2
    assert f"--ensemble {tmp_path / 'missing'}: needs policy.pt and metrics.json" in capsys.readouterr().err
