"""When decisions take effect: the latency model and the clock that schedules decisions.

The robot never stops. Decision ``k`` starts at step ``k``; its command takes effect
``latency`` seconds later (rounded to the physics step) while the previous command keeps
driving; the next decision starts when this one has taken effect (the robot's sequential
loop), but no sooner than one camera frame after it started.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: Raspberry Pi 3 time / desktop time. Table 3 of the paper: 700/170, 150/50, 75/10 ms; the
#: least-squares ratio through the origin of those three pairs is 4.04.
DEVICE_FACTORS = {"desktop": 1.0, "pi3": 4.0}


@dataclass(frozen=True)
class Latency:
    """When a decision takes effect. ``kind``:

    * ``fixed``: ``seconds`` for every decision;
    * ``measured``: ``factor`` x the policy's median compute time on this machine, calibrated
      before the run (deterministic for the run once calibrated);
    * ``live``: ``factor`` x each call's own compute time (not reproducible);
    * ``distribution``: drawn (seeded) from ``samples`` (seconds) for each decision.
    """

    kind: str = "fixed"
    seconds: float = 0.0
    factor: float = 1.0
    samples: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in ("fixed", "measured", "live", "distribution"):
            raise ValueError(f"latency kind must be fixed, measured, live or distribution, got {self.kind!r}")
        if self.kind == "distribution" and not self.samples:
            raise ValueError("latency distribution needs at least one sample")
        if self.seconds < 0 or self.factor < 0 or any(s < 0 for s in self.samples):
            raise ValueError("latency seconds, factor and samples must be >= 0")

    @classmethod
    def parse(cls, spec: "str | float | Latency") -> "Latency":
        """``0.15`` / ``"0.15"`` (fixed), ``"measured"``, ``"measured*pi3"``, ``"measured*4"``,
        ``"live*pi3"``, ``"dist:file.json"`` (a JSON list of seconds, or ``{"ms": [...]}``)."""
        if isinstance(spec, Latency):
            return spec
        if isinstance(spec, (int, float)):
            return cls("fixed", float(spec))
        text = str(spec).strip()
        if text.startswith("dist:"):
            path = Path(text[5:])
            try:
                obj = json.loads(path.read_text())
            except (OSError, ValueError) as exc:
                raise ValueError(f"latency distribution {path}: cannot read ({exc})") from None
            vals = [v / 1e3 for v in obj["ms"]] if isinstance(obj, dict) and "ms" in obj else obj
            return cls("distribution", samples=tuple(float(v) for v in vals))
        kind, _, factor = text.partition("*")
        if kind in ("measured", "live"):
            if not factor:
                return cls(kind)
            f = DEVICE_FACTORS.get(factor)
            try:
                f = float(factor) if f is None else f
            except ValueError:
                raise ValueError(f"latency {text!r}: factor must be a number or one of {sorted(DEVICE_FACTORS)}") from None
            return cls(kind, factor=f)
        try:
            return cls("fixed", float(text))
        except ValueError:
            raise ValueError(f"latency {text!r}: expected seconds, measured[*factor], live[*factor] or dist:FILE") from None

    def describe(self) -> str:
        if self.kind == "fixed":
            return f"fixed {self.seconds * 1e3:.0f} ms"
        if self.kind == "distribution":
            return f"distribution of {len(self.samples)} samples, mean {np.mean(self.samples) * 1e3:.0f} ms"
        return f"{self.kind} x {self.factor:g}"


class DecisionClock:
    """Schedules decisions and their effects in physics steps of ``dt`` seconds.

    ``command`` is what drives the wheels now; a scheduled command waits in ``pending`` until
    its effect step. ``calibrated`` is the latency (s) of ``fixed`` / ``measured`` models (the
    measured one already multiplied by its factor); ``rng`` draws ``distribution`` latencies.
    """

    def __init__(self, latency: Latency, calibrated: float, dt: float, frame_period: float,
                 rng: np.random.Generator, command: Any) -> None:
        self.latency, self.calibrated, self.dt, self.rng = latency, calibrated, dt, rng
        self.period_steps = max(1, int(round(frame_period / dt)))
        self.command = command
        self.pending: tuple[int, Any] | None = None  # (effect step, command)
        self.next_decision = 0

    def decision_due(self, k: int) -> bool:
        """Does a decision start at step ``k``?"""
        return k == self.next_decision

    def seconds(self, compute_seconds: float) -> float:
        """Latency (s) of the decision whose policy call took ``compute_seconds`` real seconds."""
        kind = self.latency.kind
        if kind == "fixed" or kind == "measured":
            return self.calibrated
        if kind == "live":
            return self.latency.factor * compute_seconds
        return float(self.rng.choice(np.asarray(self.latency.samples)))

    def schedule(self, k: int, command: Any, compute_seconds: float) -> int:
        """Start the decision made at step ``k``; returns the step its command takes effect."""
        lat_steps = int(round(self.seconds(compute_seconds) / self.dt))
        self.pending = (k + lat_steps, command)
        self.next_decision = k + max(lat_steps, self.period_steps)
        return k + lat_steps

    def apply_due(self, k: int) -> None:
        """Let the pending command take effect if its effect step has come."""
        if self.pending is not None and self.pending[0] <= k:
            self.command, self.pending = self.pending[1], None
