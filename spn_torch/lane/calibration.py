"""Calibration of P(action | frame): expected calibration error and reliability diagrams.

Using the probabilities to drive (the confidence floor) is part of the one decision rule that
the robot and the simulator share, :func:`deploy.decision.decide` (docs/robot.md).

ECE with equal-width confidence bins: ``sum_b (n_b / n) |acc_b - conf_b|`` where a frame's
confidence is its top probability and it is correct when the top action is the label.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Mapping

import numpy as np


def _check(probs: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    probs = np.asarray(probs, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    if probs.ndim != 2 or len(probs) != len(labels):
        raise ValueError(f"probs must be (n, classes) and labels (n,), got {probs.shape} and {labels.shape}")
    return probs, labels


def reliability_table(probs: np.ndarray, labels: np.ndarray, bins: int = 10) -> Dict[str, np.ndarray]:
    """Per equal-width confidence bin: ``count``, mean ``confidence``, ``accuracy`` (NaN when empty)
    and the bin ``edges`` ``(bins + 1,)``. ``probs`` ``(n, classes)``, ``labels`` ``(n,)``."""
    probs, labels = _check(probs, labels)
    if bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    conf = probs.max(1)
    correct = (probs.argmax(1) == labels).astype(np.float64)
    edges = np.linspace(0.0, 1.0, bins + 1)
    idx = np.clip(np.searchsorted(edges, conf, side="left") - 1, 0, bins - 1)  # (lo, hi] bins
    count = np.bincount(idx, minlength=bins).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_conf = np.bincount(idx, conf, bins) / count
        acc = np.bincount(idx, correct, bins) / count
    return {"count": count, "confidence": mean_conf, "accuracy": acc, "edges": edges}


def expected_calibration_error(probs: np.ndarray, labels: np.ndarray, bins: int = 10) -> float:
    """ECE in [0, 1] over ``bins`` equal-width confidence bins."""
    t = reliability_table(probs, labels, bins)
    n = t["count"].sum()
    if n == 0:
        raise ValueError("expected_calibration_error: no samples")
    used = t["count"] > 0
    return float((t["count"][used] / n * np.abs(t["accuracy"][used] - t["confidence"][used])).sum())


def calibration_summary(probs: np.ndarray, labels: np.ndarray, bins: int = 10) -> Dict[str, float]:
    """ECE, accuracy, mean confidence and negative log-likelihood of one predictor."""
    probs, labels = _check(probs, labels)
    p_true = np.clip(probs[np.arange(len(labels)), labels], 1e-12, 1.0)
    return {
        "ece": expected_calibration_error(probs, labels, bins),
        "accuracy": float((probs.argmax(1) == labels).mean()),
        "mean_confidence": float(probs.max(1).mean()),
        "nll": float(-np.log(p_true).mean()),
    }


def reliability_diagram(predictions: Mapping[str, tuple[np.ndarray, np.ndarray]], path: str | Path, bins: int = 10) -> Path:
    """Write a PNG reliability diagram (accuracy vs confidence per bin, one line per method).

    ``predictions``: ``{name: (probs (n, classes), labels (n,))}``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 4.5), dpi=100)
    ax.plot([0, 1], [0, 1], color="0.6", linestyle="--", linewidth=1, label="perfect")
    for name, (probs, labels) in predictions.items():
        t = reliability_table(probs, labels, bins)
        used = t["count"] > 0
        ece = expected_calibration_error(probs, labels, bins)
        ax.plot(t["confidence"][used], t["accuracy"][used], marker="o", markersize=3, label=f"{name} (ECE {ece:.3f})")
    ax.set_xlabel("confidence (top probability)")
    ax.set_ylabel("accuracy")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7, loc="upper left")
    sizes = sorted({len(labels) for _, labels in predictions.values()})
    ax.set_title(f"reliability of P(action | frame)\n({bins} confidence bins, "
                 f"{'/'.join(map(str, sizes))} test frames)", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def calibration_report(predictions: Mapping[str, tuple[np.ndarray, np.ndarray]], bins: int = 10) -> Dict[str, Dict[str, Any]]:
    """:func:`calibration_summary` per method plus its reliability table as lists (JSON-ready)."""
    out: Dict[str, Dict[str, Any]] = {}
    for name, (probs, labels) in predictions.items():
        t = reliability_table(probs, labels, bins)
        out[name] = {**calibration_summary(probs, labels, bins),
                     "reliability": {k: [None if np.isnan(v) else float(v) for v in t[k]] for k in ("count", "confidence", "accuracy")}}
    return out
