"""Temperature scaling of P(action | frame), fitted on the validation split.

The calibrated posterior is ``softmax(z / T)`` with ``z`` the model's class scores (an SPN's
log S(x, y), a network's logits). :func:`fit_temperature` picks the ``T`` minimizing the
negative log-likelihood of the validation labels (a one-dimensional convex problem in log T,
solved by bounded golden-section search); the policy applies it in ``policy.pt`` and
``policy.npz`` and records it in its metadata. :func:`calibration_metrics` reports the
expected calibration error before and after on the test split.
"""

from __future__ import annotations

import math
from typing import Dict

import numpy as np

from spn_torch.lane.calibration import calibration_summary

LOG_T_RANGE = (math.log(0.05), math.log(100.0))


def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def tempered_nll(scores: np.ndarray, labels: np.ndarray, temperature: float) -> float:
    """Mean negative log-likelihood of ``labels`` ``(n,)`` under ``softmax(scores / T)``, ``scores`` ``(n, C)``."""
    z = np.asarray(scores, dtype=np.float64) / temperature
    z = z - z.max(axis=1, keepdims=True)
    log_p = z - np.log(np.exp(z).sum(axis=1, keepdims=True))
    return float(-log_p[np.arange(len(labels)), labels].mean())


def fit_temperature(scores: np.ndarray, labels: np.ndarray, iterations: int = 60) -> float:
    """The temperature ``T`` in [0.05, 100] minimizing :func:`tempered_nll` on ``(scores, labels)``.

    Raises:
        ValueError: no rows, or scores that are not finite ``(n, C)``.
    """
    scores = np.asarray(scores, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    if scores.ndim != 2 or len(scores) != len(labels) or len(labels) == 0:
        raise ValueError(f"fit_temperature needs scores (n, C) and labels (n,) with n >= 1, got {scores.shape}, {labels.shape}")
    if not np.isfinite(scores).all():
        raise ValueError("fit_temperature: scores must be finite")
    lo, hi = LOG_T_RANGE
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo + (1 - ratio) * (hi - lo), lo + ratio * (hi - lo)
    fa, fb = tempered_nll(scores, labels, math.exp(a)), tempered_nll(scores, labels, math.exp(b))
    for _ in range(iterations):
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = lo + (1 - ratio) * (hi - lo)
            fa = tempered_nll(scores, labels, math.exp(a))
        else:
            lo, a, fa = a, b, fb
            b = lo + ratio * (hi - lo)
            fb = tempered_nll(scores, labels, math.exp(b))
    return float(math.exp((lo + hi) / 2))


def calibration_metrics(test_scores: np.ndarray, test_labels: np.ndarray, temperature: float,
                        bins: int = 10) -> Dict[str, float]:
    """ECE, mean confidence, accuracy and NLL on the test split before (``*_raw``) and after the temperature."""
    raw = calibration_summary(_softmax(np.asarray(test_scores, dtype=np.float64)), test_labels, bins)
    cal = calibration_summary(_softmax(np.asarray(test_scores, dtype=np.float64) / temperature), test_labels, bins)
    out = {"temperature": float(temperature)}
    out.update({f"{k}_raw": v for k, v in raw.items() if k != "accuracy"})
    out.update({k: v for k, v in cal.items() if k != "accuracy"})
    return out
