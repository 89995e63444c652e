"""Calibration: ECE on predictors with known calibration, reliability tables, confidence floor."""

from __future__ import annotations

import numpy as np
import pytest

from spn_torch.lane import calibration as cal


def synthetic(n: int, seed: int, calibrated: bool) -> tuple[np.ndarray, np.ndarray]:
    """3-class predictions whose top class is right with probability = confidence (if calibrated)."""
    rng = np.random.default_rng(seed)
    conf = rng.uniform(0.34, 1.0, n)
    top = rng.integers(0, 3, n)
    probs = np.empty((n, 3))
    probs[:] = ((1 - conf) / 2)[:, None]
    probs[np.arange(n), top] = conf
    hit = rng.random(n) < (conf if calibrated else np.minimum(1.0, conf + 0.3))
    other = (top + rng.integers(1, 3, n)) % 3
    return probs, np.where(hit, top, other)


def test_calibrated_predictor_has_small_ece():
    probs, labels = synthetic(100_000, 0, True)
    assert cal.expected_calibration_error(probs, labels) < 0.01
    probs2, labels2 = synthetic(100_000, 1, False)
    assert cal.expected_calibration_error(probs2, labels2) > 0.15


def test_ece_hand_computed():
    probs = np.array([[0.9, 0.05, 0.05], [0.9, 0.05, 0.05], [0.4, 0.35, 0.25], [0.2, 0.7, 0.1]])
    labels = np.array([0, 1, 0, 1])
    # bins: 0.9 -> acc 0.5 (2 frames); 0.4 -> acc 1; 0.7 -> acc 1
    want = 2 / 4 * abs(0.5 - 0.9) + 1 / 4 * abs(1 - 0.4) + 1 / 4 * abs(1 - 0.7)
    assert cal.expected_calibration_error(probs, labels, bins=10) == pytest.approx(want)
    t = cal.reliability_table(probs, labels, bins=10)
    assert t["count"].sum() == 4 and t["count"][8] == 2 and np.isnan(t["accuracy"][0])
    wrong = np.array([[1.0, 0.0, 0.0]] * 3)
    assert cal.expected_calibration_error(wrong, np.array([1, 2, 1])) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="probs must be"):
        cal.expected_calibration_error(probs, labels[:2])


def test_summary_report_and_diagram(tmp_path):
    probs, labels = synthetic(500, 2, True)
    s = cal.calibration_summary(probs, labels)
    assert set(s) == {"ece", "accuracy", "mean_confidence", "nll"} and s["nll"] > 0
    rep = cal.calibration_report({"a": (probs, labels)}, bins=5)
    assert len(rep["a"]["reliability"]["count"]) == 5
    path = cal.reliability_diagram({"a": (probs, labels), "b": synthetic(500, 3, False)}, tmp_path / "rel.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
