"""What a run records while it drives: lane statistics per step and the decision log."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


class LaneStats:
    """Per-step lane statistics of the offset ``d`` from the centreline (m).

    In the lane: ``|d| < half``; on a marking: ``half <= |d| <= outer``; off the lane:
    ``|d| > outer`` (each entry is an off-lane event; the first one's progress is kept).
    """

    def __init__(self, half: float, outer: float) -> None:
        self.half, self.outer = half, outer
        self.in_lane = self.on_mark = self.off_events = 0
        self.was_off = False
        self.first_off_at: float | None = None

    def observe(self, d: float, progress: float) -> None:
        """Count one step spent at offset ``d`` after ``progress`` metres."""
        ad = abs(d)
        self.in_lane += ad < self.half
        self.on_mark += self.half <= ad <= self.outer
        off = ad > self.outer
        if off and not self.was_off:
            self.off_events += 1
            self.first_off_at = progress if self.first_off_at is None else self.first_off_at
        self.was_off = off


class DecisionLog:
    """Every decision: start time, effect time (s), probabilities ``(3,)``, the command (action,
    speed scale, reason, unfamiliar flag), log P(frame) (NaN when the policy gives none) and the
    policy's real compute seconds."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.effect_t: list[float] = []
        self.probs: list[np.ndarray] = []
        self.action: list[int] = []
        self.scale: list[float] = []
        self.reason: list[str] = []
        self.unfamiliar: list[bool] = []
        self.log_px: list[float] = []
        self.compute_s: list[float] = []

    def __len__(self) -> int:
        return len(self.t)

    def add(self, t: float, effect_t: float, probs: np.ndarray, command: Any, log_px: float | None,
            compute_s: float) -> None:
        """Log one decision; ``command`` has ``action``, ``scale``, ``reason`` (and ``unfamiliar``)."""
        self.t.append(t), self.effect_t.append(effect_t), self.probs.append(probs)
        self.action.append(int(command.action)), self.scale.append(float(command.scale))
        self.reason.append(str(command.reason)), self.unfamiliar.append(bool(getattr(command, "unfamiliar", False)))
        self.log_px.append(math.nan if log_px is None else float(log_px)), self.compute_s.append(compute_s)

    def summary(self, elapsed: float) -> dict[str, Any]:
        """Decision metrics of a run that lasted ``elapsed`` simulated seconds."""
        n = len(self.t)
        reasons: dict[str, int] = {}
        for r in self.reason:
            reasons[r] = reasons.get(r, 0) + 1
        return {
            "decisions": n,
            "decisions_per_second": n / elapsed,
            "latency_mean_s": float(np.mean(np.array(self.effect_t) - np.array(self.t))) if n else None,
            "compute_ms_median": 1e3 * float(np.median(self.compute_s)) if n else None,
            "action_counts": np.bincount(np.array(self.action, dtype=np.int64), minlength=3).tolist(),
            "speed_scale_mean": float(np.mean(self.scale)) if n else None,
            "reason_counts": dict(sorted(reasons.items())),
            "unfamiliar_decisions": int(sum(self.unfamiliar)),
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """``t``, ``effect_t``, ``scale``, ``log_px``, ``compute_s`` ``(n,)``, ``probs`` ``(n, 3)``,
        ``action`` int64 ``(n,)``, ``reason`` str ``(n,)``, ``unfamiliar`` bool ``(n,)``."""
        return {"t": np.array(self.t), "effect_t": np.array(self.effect_t),
                "probs": np.array(self.probs).reshape(-1, 3), "action": np.array(self.action, dtype=np.int64),
                "scale": np.array(self.scale), "reason": np.array(self.reason, dtype=str),
                "unfamiliar": np.array(self.unfamiliar, dtype=bool), "log_px": np.array(self.log_px),
                "compute_s": np.array(self.compute_s)}
