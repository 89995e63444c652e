"""The one decision rule: policy output -> command. The robot's driver and the simulator call it.

:func:`decide` is pure (numpy only, no I/O, no clock): ``decide(probs, log_px, state, config)
-> (Command, new_state)``. Per decision:

1. ``probs`` must be 3 probabilities: finite, each in [0, 1] and summing to 1 within
   ``config.prob_tolerance``; anything else raises :class:`InvalidPolicyOutput` (the driver
   stops the motors and exits 7, ``POLICY_FAILED``).
2. ``action`` = argmax (ties go to the lower id: UP before LEFT before RIGHT).
3. Confidence floor: when ``max(probs) < confidence_floor`` the power/speed ``scale`` is
   ``slow_factor`` (0 = stop while unsure), else 1. The action stays the argmax -- the
   previous action is never held (docs/robot.md explains why).
4. Out-of-distribution gate: the frame is *unfamiliar* when ``log_px < ood_threshold``.
   ``state.ood_streak`` counts consecutive unfamiliar frames; once it reaches
   ``ood_patience`` the gate acts (``slow``: scale at most ``slow_factor``; ``stop``: scale 0;
   ``ignore``: only flagged). One familiar frame resets the streak.
5. ``reason`` says what set the scale: ``confident``, ``unsure``, ``unfamiliar`` or
   ``unsure+unfamiliar``.

A simulator keeps one :class:`Decider` per run (it carries the state) and applies
``command.scale`` to both wheel speeds of ``command.action``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np

from deploy.spec import ACTIONS, NUM_ACTIONS

OOD_ACTIONS = ("ignore", "slow", "stop")
REASONS = ("confident", "unsure", "unfamiliar", "unsure+unfamiliar")


class InvalidPolicyOutput(ValueError):
    """The policy's answer is not 3 probabilities (or its log P(frame) is unusable)."""


@dataclass(frozen=True)
class DecisionConfig:
    """How probabilities become a command (all validated on construction).

    ``confidence_floor`` in [0, 1] (0 = off); ``slow_factor`` in [0, 1] (0 = stop);
    ``ood_action`` ignore/slow/stop; ``ood_threshold`` a finite log-likelihood or None (no
    gate); ``ood_patience`` >= 1 consecutive unfamiliar frames before the gate acts;
    ``prob_tolerance`` in (0, 0.5): slack for "in [0, 1]" and "sums to 1".
    """

    confidence_floor: float = 0.0
    slow_factor: float = 0.5
    ood_action: str = "ignore"
    ood_threshold: float | None = None
    ood_patience: int = 1
    prob_tolerance: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("confidence_floor", "slow_factor"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise ValueError(f"DecisionConfig.{name} must be a number in [0, 1], got {v!r}")
        if self.ood_action not in OOD_ACTIONS:
            raise ValueError(f"DecisionConfig.ood_action must be one of {OOD_ACTIONS}, got {self.ood_action!r}")
        t = self.ood_threshold
        if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t)):
            raise ValueError(f"DecisionConfig.ood_threshold must be a finite number or None, got {t!r}")
        p = self.ood_patience
        if isinstance(p, bool) or not isinstance(p, int) or p < 1:
            raise ValueError(f"DecisionConfig.ood_patience must be an integer >= 1, got {p!r}")
        tol = self.prob_tolerance
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 0.0 < tol < 0.5:
            raise ValueError(f"DecisionConfig.prob_tolerance must be in (0, 0.5), got {tol!r}")

    @property
    def gate_active(self) -> bool:
        """True when unfamiliar frames change the command (a threshold and slow/stop)."""
        return self.ood_threshold is not None and self.ood_action != "ignore"

    def with_metadata(self, metadata: Mapping[str, Any]) -> "DecisionConfig":
        """This config with ``ood_threshold`` taken from policy metadata when it is None here."""
        if self.ood_threshold is not None or metadata.get("ood_threshold") is None:
            return self
        return replace(self, ood_threshold=float(metadata["ood_threshold"]))


@dataclass(frozen=True)
class DecisionState:
    """What one decision hands to the next: consecutive unfamiliar frames so far."""

    ood_streak: int = 0


@dataclass(frozen=True)
class Command:
    """One decision. ``action``: 0 UP, 1 LEFT, 2 RIGHT; ``scale`` in [0, 1] multiplies the
    motor powers (robot) or both wheel speeds (simulator), 0 = motors off; ``reason``: one of
    :data:`REASONS`; ``confidence``: max probability; ``unfamiliar``: log P(frame) was below the
    threshold (flagged whether or not the gate acted)."""

    action: int
    scale: float
    reason: str
    confidence: float
    unfamiliar: bool

    @property
    def name(self) -> str:
        return ACTIONS[self.action]


def check_probs(probs: Any, tolerance: float = 1e-3) -> np.ndarray:
    """``probs`` as float64 ``(3,)`` if it is a probability vector, else :class:`InvalidPolicyOutput`."""
    try:
        p = np.asarray(probs, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InvalidPolicyOutput(f"policy returned {probs!r}, not numbers ({exc})") from None
    if p.shape != (NUM_ACTIONS,):
        raise InvalidPolicyOutput(f"policy returned {p.size} values {p.tolist()}, expected {NUM_ACTIONS} probabilities")
    if not np.all(np.isfinite(p)):
        raise InvalidPolicyOutput(f"policy returned non-finite values {p.tolist()}")
    if p.min() < -tolerance or p.max() > 1.0 + tolerance:
        raise InvalidPolicyOutput(f"policy returned {p.tolist()}: values outside [0, 1] are not probabilities")
    if abs(p.sum() - 1.0) > tolerance:
        raise InvalidPolicyOutput(f"policy returned {p.tolist()}: sum {p.sum():.6g} is not 1 (tolerance {tolerance:g})")
    return p


def decide(probs: Any, log_px: float | None, state: DecisionState,
           config: DecisionConfig) -> tuple[Command, DecisionState]:
    """One decision from ``probs`` ``(3,)`` (or ``(1, 3)``) and ``log_px`` (log P(frame), or None
    for a policy without evidence). Returns the command and the state for the next decision.

    Raises :class:`InvalidPolicyOutput` for non-probabilities, a non-finite ``log_px``, or a
    missing ``log_px`` while the OOD gate is active.
    """
    p = check_probs(probs, config.prob_tolerance)
    action = int(np.argmax(p))
    confidence = float(p[action])
    unsure = confidence < config.confidence_floor
    scale = config.slow_factor if unsure else 1.0
    unfamiliar = False
    if config.ood_threshold is not None:
        if log_px is None:
            if config.gate_active:
                raise InvalidPolicyOutput(
                    f"the OOD gate ({config.ood_action}) needs log P(frame), but the policy gave none")
        else:
            log_px = float(log_px)
            if math.isnan(log_px) or log_px == math.inf:
                raise InvalidPolicyOutput(f"policy returned log P(frame) = {log_px}")
            unfamiliar = log_px < config.ood_threshold
    streak = state.ood_streak + 1 if unfamiliar else 0
    gated = unfamiliar and streak >= config.ood_patience and config.ood_action != "ignore"
    if gated:
        scale = 0.0 if config.ood_action == "stop" else min(scale, config.slow_factor)
    reason = "unsure+unfamiliar" if unsure and gated else "unfamiliar" if gated else "unsure" if unsure else "confident"
    return Command(action, float(scale), reason, confidence, unfamiliar), DecisionState(streak)


class Decider:
    """:func:`decide` with its state kept between calls, for a simulator or driver loop.

    ``Decider(config).step(probs, log_px) -> Command``; ``reset()`` starts a new run.
    """

    def __init__(self, config: DecisionConfig = DecisionConfig()) -> None:
        self.config = config
        self.state = DecisionState()

    def step(self, probs: Any, log_px: float | None = None) -> Command:
        command, self.state = decide(probs, log_px, self.state, self.config)
        return command

    def reset(self) -> None:
        self.state = DecisionState()
