"""Drivers the simulator can run: the expert, a policy file (``policy.pt`` or ``policy.npz``), a
slowed wrapper.

A policy answers ``(1, 3)`` probabilities of UP, LEFT, RIGHT for one frame (and the true pose,
which only the expert reads); :meth:`SimPolicy.answer` adds log P(frame) where the policy has it
(SPN policies), for the decision rule's out-of-distribution gate. Policy files are loaded by
the robot's own loader, :func:`deploy.runtime.load_policy`, so the simulator drives exactly
what the robot would run, with either runtime. Every failure is a :class:`PolicyError` (the
robot driver's class) naming the policy.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from deploy.driver import PolicyError
from deploy.runtime import load_policy
from deploy.spec import PolicyFormatError
from spn_torch.lane.world.expert import expert_actions
from spn_torch.lane.world.track import Track

__all__ = ["ExpertPolicy", "PolicyError", "RuntimePolicy", "SimPolicy", "SlowPolicy", "load_sim_policy"]


class SimPolicy:
    """A driver: ``__call__(frames uint8 (1, 45, 80, 3) or None, poses (1, 3)) -> (1, 3)`` probs.

    ``has_evidence``: :meth:`answer` can also give log P(frame) ``(1,)``.
    """

    name: str = "policy"
    needs_frame: bool = True
    has_evidence: bool = False
    metadata: dict[str, Any] = {}

    def __call__(self, frames: np.ndarray | None, poses: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def answer(self, frames: np.ndarray | None, poses: np.ndarray, evidence: bool) -> tuple[Any, Any]:
        """``(probs (1, 3), log P(frame) (1,) or None)``; the evidence only when asked for and known."""
        return self(frames, poses), None


class ExpertPolicy(SimPolicy):
    """The data generator's expert (:func:`expert_actions`) on the true pose: one-hot answers."""

    needs_frame = False

    def __init__(self, track: Track, lookahead: float = 0.25, deadband: float = 0.2) -> None:
        self.track, self.lookahead, self.deadband = track, lookahead, deadband
        self.name = "expert"
        self.metadata = {"model": "expert", "lookahead": lookahead, "deadband": deadband}

    def __call__(self, frames: np.ndarray | None, poses: np.ndarray) -> np.ndarray:
        a = expert_actions(self.track, poses, self.lookahead, self.deadband)
        return np.eye(3)[a]


class RuntimePolicy(SimPolicy):
    """A policy file run by the robot's runtime (:func:`deploy.runtime.load_policy`): TorchScript
    ``.pt`` or numpy ``.npz``; uint8 BGR frames in, probabilities (and log P(frame)) out."""

    def __init__(self, runtime: Any, name: str = "policy") -> None:
        self.runtime, self.name = runtime, name
        self.metadata = dict(getattr(runtime, "metadata", {}) or {})
        self.has_evidence = bool(getattr(runtime, "has_evidence", hasattr(runtime, "predict_with_evidence")))

    @classmethod
    def load(cls, path: str | Path, threads: int | None = None) -> "RuntimePolicy":
        """Load ``path``; ``threads`` sets torch's thread count for a ``.pt`` (None: leave it).
        A missing, corrupt or mismatched file is a :class:`PolicyError` naming it."""
        try:
            runtime = load_policy(path, threads=threads)
        except PolicyFormatError as exc:
            raise PolicyError(f"{path}: cannot load policy ({exc})") from None
        p = Path(path)
        return cls(runtime, name=p.parent.name if p.stem == "policy" and p.parent.name else p.stem)

    def __call__(self, frames: np.ndarray | None, poses: np.ndarray) -> np.ndarray:
        return self.runtime.predict(frames)

    def answer(self, frames: np.ndarray | None, poses: np.ndarray, evidence: bool) -> tuple[Any, Any]:
        if evidence and self.has_evidence:
            return self.runtime.predict_with_evidence(frames)
        return self.runtime.predict(frames), None


class SlowPolicy(SimPolicy):
    """Wraps a policy and sleeps ``delay`` real seconds per call (for latency experiments)."""

    def __init__(self, inner: SimPolicy, delay: float) -> None:
        self.inner, self.delay = inner, delay
        self.name, self.needs_frame, self.metadata = f"{inner.name}+{delay * 1e3:.0f}ms", inner.needs_frame, inner.metadata
        self.has_evidence = inner.has_evidence

    def __call__(self, frames: np.ndarray | None, poses: np.ndarray) -> np.ndarray:
        time.sleep(self.delay)
        return self.inner(frames, poses)

    def answer(self, frames: np.ndarray | None, poses: np.ndarray, evidence: bool) -> tuple[Any, Any]:
        time.sleep(self.delay)
        return self.inner.answer(frames, poses, evidence)


def load_sim_policy(spec: str | Path | SimPolicy, track: Track, threads: int | None = None) -> SimPolicy:
    """``"expert"``, a ``policy.pt`` / ``policy.npz`` path or a :class:`SimPolicy` -> a
    :class:`SimPolicy` (:class:`PolicyError` if it cannot be loaded)."""
    if isinstance(spec, SimPolicy):
        return spec
    if str(spec) == "expert":
        return ExpertPolicy(track)
    return RuntimePolicy.load(spec, threads=threads)
