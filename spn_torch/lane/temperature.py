"""Temperature scaling of P(action | frame), fitted on held-out frames (never the test split).

The calibrated posterior is ``softmax(z / T)`` with ``z`` the model's class scores (an SPN's
log S(x, y), a network's logits). :func:`fit_temperature` picks the ``T`` minimizing the
negative log-likelihood of the fit set's labels (a one-dimensional convex problem in log T,
solved by bounded golden-section search); the policy applies it in ``policy.pt`` and
``policy.npz`` and records it in its metadata. :func:`calibration_metrics` reports the
expected calibration error before and after on the test split.

The fit set is chosen by ``data.calibration_fit`` (:data:`FIT_SETS`): ``calibration`` (the
``data.calibration_frames`` rendered from held-out worlds, the synthetic default),
``validation`` (the early-stopping split; the only choice for sources without a calibration
set) or ``pooled`` (both). :func:`fit_temperature_ece` (a grid minimizing the binned ECE),
:func:`fit_temperature_brier` (the Brier score) and :func:`fit_temperature_match` (mean
confidence = accuracy) are the alternative objectives benchmarks/bench_calibration.py compares
(:data:`FITS`); none beat the NLL on every seed of the tuning set, so the NLL is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Dict, Mapping, Tuple

import numpy as np

from spn_torch.lane.calibration import calibration_summary, expected_calibration_error

#: the temperatures a fit may choose: [0.05, 10000]. The upper end is wide because LearnSPN policies'
#: class scores differ by hundreds of nats (up to 100 it bound their fits; docs/pipeline.md "Calibration")
T_MIN, T_MAX = 0.05, 1.0e4
LOG_T_RANGE = (math.log(T_MIN), math.log(T_MAX))
#: what ``data.calibration_fit`` may name
FIT_SETS = ("calibration", "validation", "pooled")


def softmax(z: np.ndarray) -> np.ndarray:
    """Row-wise softmax of scores ``(n, C)``."""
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
    """The temperature ``T`` in [0.05, 10000] minimizing :func:`tempered_nll` on ``(scores, labels)``.

    Raises:
        ValueError: no rows, or scores that are not finite ``(n, C)``.
    """
    scores = np.asarray(scores, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    if scores.ndim != 2 or len(scores) != len(labels) or len(labels) == 0:
        raise ValueError(f"fit_temperature needs scores (n, C) and labels (n,) with n >= 1, got {scores.shape}, {labels.shape}")
    if not np.isfinite(scores).all():
        raise ValueError("fit_temperature: scores must be finite")
    return _golden_log_t(lambda t: tempered_nll(scores, labels, t), iterations)


def _golden_log_t(loss: Callable[[float], float], iterations: int) -> float:
    """The T in [0.05, 10000] minimizing ``loss(T)`` by golden-section search in log T (``iterations`` steps)."""
    lo, hi = LOG_T_RANGE
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo + (1 - ratio) * (hi - lo), lo + ratio * (hi - lo)
    fa, fb = loss(math.exp(a)), loss(math.exp(b))
    for _ in range(iterations):
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = lo + (1 - ratio) * (hi - lo)
            fa = loss(math.exp(a))
        else:
            lo, a, fa = a, b, fb
            b = lo + ratio * (hi - lo)
            fb = loss(math.exp(b))
    return float(math.exp((lo + hi) / 2))


def fit_temperature_ece(scores: np.ndarray, labels: np.ndarray, bins: int = 10, grid: int = 241) -> float:
    """The temperature on a log grid over [0.2, 20] minimizing the ``bins``-bin ECE of ``(scores (n, C), labels (n,))``.

    ECE is piecewise constant in T (frames change bins), so a grid, not a line search; ties go
    to the T closest to 1.
    """
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 2 or len(scores) != len(labels) or len(labels) == 0:
        raise ValueError(f"fit_temperature_ece needs scores (n, C) and labels (n,) with n >= 1, got {scores.shape}")
    temps = np.exp(np.linspace(math.log(0.2), math.log(20.0), grid))
    eces = np.array([expected_calibration_error(softmax(scores / t), labels, bins) for t in temps])
    best = np.flatnonzero(eces <= eces.min() + 1e-12)
    return float(temps[best[np.argmin(np.abs(np.log(temps[best])))]])


def _checked(scores: np.ndarray, labels: np.ndarray, name: str) -> Tuple[np.ndarray, np.ndarray]:
    scores = np.asarray(scores, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    if scores.ndim != 2 or len(scores) != len(labels) or len(labels) == 0:
        raise ValueError(f"{name} needs scores (n, C) and labels (n,) with n >= 1, got {scores.shape}, {labels.shape}")
    if not np.isfinite(scores).all():
        raise ValueError(f"{name}: scores must be finite")
    return scores, labels


def tempered_brier(scores: np.ndarray, labels: np.ndarray, temperature: float) -> float:
    """Mean Brier score ``sum_c (p_c - [c = y])^2`` of ``softmax(scores (n, C) / T)`` against ``labels`` ``(n,)``."""
    p = softmax(np.asarray(scores, dtype=np.float64) / temperature)
    p[np.arange(len(labels)), labels] -= 1.0
    return float((p * p).sum(axis=1).mean())


def fit_temperature_brier(scores: np.ndarray, labels: np.ndarray, iterations: int = 60) -> float:
    """The temperature in [0.05, 10000] minimizing :func:`tempered_brier` (golden-section search in log T).

    The Brier score is proper and bin-free like the NLL but bounded per frame, so a few
    confidently wrong frames weigh less than under the NLL.
    """
    scores, labels = _checked(scores, labels, "fit_temperature_brier")
    return _golden_log_t(lambda t: tempered_brier(scores, labels, t), iterations)


def fit_temperature_match(scores: np.ndarray, labels: np.ndarray, iterations: int = 60) -> float:
    """The temperature in [0.05, 10000] at which the mean top probability of ``softmax(scores (n, C) / T)``
    equals the accuracy of ``scores`` on ``labels`` ``(n,)`` (bisection in log T).

    The mean top probability falls monotonically as T grows (from 1 towards 1/C) and the
    accuracy does not depend on T, so the root is unique; an accuracy outside the reachable
    range gives the nearer end of [0.05, 10000]. Bin-free, it targets mean confidence - accuracy
    directly and ignores how confidence is spread over frames.
    """
    scores, labels = _checked(scores, labels, "fit_temperature_match")
    accuracy = float((scores.argmax(axis=1) == labels).mean())
    lo, hi = LOG_T_RANGE
    for _ in range(iterations):
        mid = (lo + hi) / 2
        if softmax(scores / math.exp(mid)).max(axis=1).mean() > accuracy:
            lo = mid  # still overconfident: a higher temperature
        else:
            hi = mid
    return float(math.exp((lo + hi) / 2))


#: temperature objectives by name (benchmarks/bench_calibration.py compares them)
FITS = {"nll": fit_temperature, "ece": fit_temperature_ece, "brier": fit_temperature_brier,
        "match": fit_temperature_match}


def check_calibration_map(data_cfg: Mapping[str, Any]) -> str:
    """``data.calibration_map`` of a ``data`` config: one of :data:`MAPS` (default ``temperature``).
    Raises ValueError naming the field."""
    value = data_cfg.get("calibration_map", "temperature")
    if value not in MAPS:
        raise ValueError(f"data.calibration_map must be one of {', '.join(MAPS)}, got {value!r}")
    return str(value)


def _no_calibration_frames(how: str) -> ValueError:
    """The error for ``data.calibration_fit`` = ``how`` (calibration / pooled) without calibration frames."""
    return ValueError(f"data.calibration_fit={how} but data.calibration_frames is 0: no calibration frames "
                      "(set data.calibration_frames > 0 or data.calibration_fit=validation)")


def check_calibration_fit(data_cfg: Mapping[str, Any]) -> str:
    """``data.calibration_fit`` of a ``data`` config, validated before any data is loaded: one of
    :data:`FIT_SETS` (default ``validation``); ``calibration`` / ``pooled`` need a source with a
    calibration set and ``data.calibration_frames`` > 0. Raises ValueError naming the field."""
    value = data_cfg.get("calibration_fit", "validation")
    if value not in FIT_SETS:
        raise ValueError(f"data.calibration_fit must be one of {', '.join(FIT_SETS)}, got {value!r}")
    if value != "validation":
        if "calibration_frames" not in data_cfg:
            raise ValueError(f"data.calibration_fit={value} needs a calibration set (data.calibration_frames, "
                             f"synthetic source only; data.source={data_cfg.get('source')}); use data.calibration_fit=validation")
        n = data_cfg.get("calibration_frames")
        if isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n == 0:
            raise _no_calibration_frames(value)
    return str(value)


def fit_set(data: Any, how: str) -> Tuple[np.ndarray, np.ndarray, str]:
    """``(frames (n, 45, 80, 3), labels (n,), fitted_on)``: the rows ``data.calibration_fit`` = ``how``
    names, from a :class:`~spn_torch.lane.datasets.LaneData`. ``fitted_on`` is ``calibration``,
    ``validation``, ``validation+calibration`` or ``none (...)`` when the set is empty (T = 1).

    Raises:
        ValueError: naming ``data.calibration_fit`` / ``data.calibration_frames`` when the set
            asked for is empty (``calibration`` or ``pooled`` without calibration frames).
    """
    if how not in FIT_SETS:
        raise ValueError(f"data.calibration_fit must be one of {', '.join(FIT_SETS)}, got {how!r}")
    n_cal, n_val = len(data.calib_labels), len(data.valid_labels)
    if how in ("calibration", "pooled") and n_cal == 0:
        raise _no_calibration_frames(how)
    if how == "calibration":
        return data.calib_frames, data.calib_labels, "calibration"
    if how == "pooled" and n_val:
        return (np.concatenate([data.valid_frames, data.calib_frames]),
                np.concatenate([data.valid_labels, data.calib_labels]), "validation+calibration")
    if how == "pooled":
        return data.calib_frames, data.calib_labels, "calibration"
    if n_val == 0:
        return data.valid_frames, data.valid_labels, "none (no validation split)"
    return data.valid_frames, data.valid_labels, "validation"


def calibration_metrics(test_scores: np.ndarray, test_labels: np.ndarray, temperature: float,
                        bins: int = 10, frame_temperatures: np.ndarray | None = None) -> Dict[str, float]:
    """ECE, mean confidence, accuracy and NLL on the test split before (``*_raw``) and after the
    temperature: ``temperature``, or each frame's own (``frame_temperatures`` ``(n,)``, an
    evidence map; ``temperature`` is then only recorded)."""
    scores = np.asarray(test_scores, dtype=np.float64)
    raw = calibration_summary(softmax(scores), test_labels, bins)
    t = temperature if frame_temperatures is None else np.asarray(frame_temperatures, dtype=np.float64)[:, None]
    cal = calibration_summary(softmax(scores / t), test_labels, bins)
    out = {"temperature": float(temperature), "temperature_at_bound": temperature_at_bound(temperature)}
    out.update({f"{k}_raw": v for k, v in raw.items() if k != "accuracy"})
    out.update({k: v for k, v in cal.items() if k != "accuracy"})
    return out


def temperature_at_bound(temperature: float) -> bool:
    """Whether a fitted ``temperature`` sits at an end of [0.05, 10000]: the fit wanted a temperature
    outside the range, so the calibrated probabilities are less calibrated than the range allows."""
    log_t = math.log(float(temperature))
    return bool(min(abs(log_t - LOG_T_RANGE[0]), abs(log_t - LOG_T_RANGE[1])) < 1e-6)


#: what ``data.calibration_map`` may name: one temperature, or a temperature of the frame's evidence
MAPS = ("temperature", "evidence")


@dataclass(frozen=True)
class EvidenceTemperature:
    """A temperature of the frame's own evidence: ``log T(x) = log_t0 + slope * (f(x) - ref)``,
    clipped to ``[log_t_lo, log_t_hi]``, with ``f(x) = max_y s(x, y)`` the frame's top class score
    (for an SPN log P(pixels) + log max_y P(y | x), within log 3 of the pixel network's log
    likelihood of the frame; the appearance factor does not enter). The policy computes it from
    the class scores it already has, so the map costs a few element-wise operations per frame.

    ``log_t_lo`` is the smallest log T of the fit frames (the map never sharpens a frame more
    than it sharpened one it was fitted on), ``log_t_hi`` log 10000. ``slope`` 0 is one
    temperature ``exp(log_t0)``.
    """

    log_t0: float
    slope: float
    ref: float
    log_t_lo: float = LOG_T_RANGE[0]
    log_t_hi: float = LOG_T_RANGE[1]

    def log_temperature(self, top_scores: np.ndarray) -> np.ndarray:
        """log T ``(n,)`` of frames with top class scores ``top_scores`` ``(n,)``."""
        f = np.asarray(top_scores, dtype=np.float64)
        return np.clip(self.log_t0 + self.slope * (f - self.ref), self.log_t_lo, self.log_t_hi)

    def to_dict(self) -> Dict[str, float]:
        """The map's fields (JSON-ready; the policy metadata records them)."""
        return {"feature": "top_class_score", "log_t0": self.log_t0, "slope": self.slope, "ref": self.ref,
                "log_t_lo": self.log_t_lo, "log_t_hi": self.log_t_hi}


def _rowwise_nll_and_grad(scores: np.ndarray, labels: np.ndarray, log_t: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Per-row NLL ``(n,)`` of ``softmax(scores / T_i)`` and its derivative in ``log T_i`` ``(n,)``."""
    t = np.exp(log_t)[:, None]
    z = scores / t
    z = z - z.max(axis=1, keepdims=True)
    p = np.exp(z)
    p /= p.sum(axis=1, keepdims=True)
    log_p = np.log(np.clip(p[np.arange(len(labels)), labels], 1e-300, None))
    # d(-log p_y)/d log T = (s_y - E_p[s]) / T
    grad = (scores[np.arange(len(labels)), labels] - (p * scores).sum(axis=1)) / t[:, 0]
    return -log_p, grad


def fit_evidence_temperature(scores: np.ndarray, top_scores: np.ndarray, labels: np.ndarray) -> EvidenceTemperature:
    """The :class:`EvidenceTemperature` minimizing the mean NLL of ``labels`` ``(n,)`` under
    ``softmax(scores (n, C) / T(x))`` with ``log T = a + b z``, ``z`` the fit frames' standardised
    top class scores ``top_scores`` ``(n,)`` (L-BFGS from the one-temperature NLL fit, ``b`` = 0;
    ``scores`` may be any per-row shift of the class scores, e.g. log posteriors). With fewer
    than two distinct feature values it is one temperature (slope 0).

    Raises:
        ValueError: no rows, shapes that disagree, or values that are not finite.
    """
    from scipy.optimize import minimize

    scores, labels = _checked(scores, labels, "fit_evidence_temperature")
    f = np.asarray(top_scores, dtype=np.float64)
    if f.shape != labels.shape or not np.isfinite(f).all():
        raise ValueError(f"fit_evidence_temperature: top_scores must be finite (n,) = {labels.shape}, got {f.shape}")
    a0 = math.log(fit_temperature(scores, labels))
    ref, sd = float(f.mean()), float(f.std())
    if not sd > 0:
        return EvidenceTemperature(a0, 0.0, ref)
    z = (f - ref) / sd

    def loss(c: np.ndarray) -> Tuple[float, np.ndarray]:
        log_t = np.clip(c[0] + c[1] * z, *LOG_T_RANGE)
        nll, g = _rowwise_nll_and_grad(scores, labels, log_t)
        return float(nll.mean()), np.array([g.mean(), (g * z).mean()])

    c = minimize(loss, np.array([a0, 0.0]), jac=True, method="L-BFGS-B").x
    log_t = np.clip(c[0] + c[1] * z, *LOG_T_RANGE)
    return EvidenceTemperature(float(c[0]), float(c[1] / sd), ref, float(log_t.min()), LOG_T_RANGE[1])
