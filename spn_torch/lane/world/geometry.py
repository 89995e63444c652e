"""Small plane-geometry helpers: angle wrapping and resampling of closed polylines."""

from __future__ import annotations

import numpy as np


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles to ``[-pi, pi)``."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def densify(pts: np.ndarray, step: float) -> np.ndarray:
    """Resample a closed polyline ``(n, 2)`` so consecutive points are at most ``step`` apart."""
    nxt = np.roll(pts, -1, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(*(nxt - pts).T) / step).astype(int))
    idx = np.repeat(np.arange(len(pts)), n)
    frac = np.concatenate([np.arange(k) / k for k in n])
    return pts[idx] + frac[:, None] * (nxt - pts)[idx]
