"""Drivers the simulator can run: the expert, a TorchScript ``policy.pt``, a slowed wrapper.

A policy answers ``(1, 3)`` probabilities of UP, LEFT, RIGHT for one frame (and the true pose,
which only the expert reads).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from spn_torch.lane.world.expert import expert_actions
from spn_torch.lane.world.track import Track


class PolicyError(RuntimeError):
    """A policy failed to load, raised, timed out or returned a bad answer; the message says which."""


class SimPolicy:
    """A driver: ``__call__(frames uint8 (1, 45, 80, 3) or None, poses (1, 3)) -> (1, 3)`` probs."""

    name: str = "policy"
    needs_frame: bool = True
    metadata: dict[str, Any] = {}

    def __call__(self, frames: np.ndarray | None, poses: np.ndarray) -> np.ndarray:
        raise NotImplementedError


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


class TorchPolicy(SimPolicy):
    """A TorchScript ``policy.pt`` driven as it is: uint8 BGR frames in, probabilities out."""

    def __init__(self, module: Any, metadata: dict[str, Any], name: str = "policy") -> None:
        self.module, self.metadata, self.name = module, metadata, name

    @classmethod
    def load(cls, path: str | Path) -> "TorchPolicy":
        from spn_torch.lane.policy import load_policy

        try:
            module, meta = load_policy(path)
        except Exception as exc:  # noqa: BLE001 - any load failure is reported the same way
            raise PolicyError(f"{path}: cannot load policy ({type(exc).__name__}: {exc})") from None
        name = Path(path).parent.name if Path(path).name == "policy.pt" else Path(path).stem
        return cls(module, meta, name=name)

    def __call__(self, frames: np.ndarray | None, poses: np.ndarray) -> np.ndarray:
        import torch

        with torch.inference_mode():
            out = self.module(torch.from_numpy(np.ascontiguousarray(frames)))
        return out.detach().cpu().numpy() if hasattr(out, "detach") else np.asarray(out)


class SlowPolicy(SimPolicy):
    """Wraps a policy and sleeps ``delay`` real seconds per call (for latency experiments)."""

    def __init__(self, inner: SimPolicy, delay: float) -> None:
        self.inner, self.delay = inner, delay
        self.name, self.needs_frame, self.metadata = f"{inner.name}+{delay * 1e3:.0f}ms", inner.needs_frame, inner.metadata

    def __call__(self, frames: np.ndarray | None, poses: np.ndarray) -> np.ndarray:
        time.sleep(self.delay)
        return self.inner(frames, poses)


def check_probs(out: Any, name: str) -> np.ndarray:
    """``(3,)`` float probabilities from a policy answer, or :class:`PolicyError`."""
    arr = np.asarray(out, dtype=np.float64)
    if arr.shape != (1, 3):
        raise PolicyError(f"policy {name!r} returned shape {tuple(arr.shape)}, expected (1, 3) probabilities")
    if not np.all(np.isfinite(arr)):
        raise PolicyError(f"policy {name!r} returned non-finite values {arr[0].tolist()}")
    return arr[0]


def load_sim_policy(spec: str | SimPolicy, track: Track) -> SimPolicy:
    """``"expert"`` or a ``policy.pt`` path -> a :class:`SimPolicy` (:class:`PolicyError` if it fails)."""
    if isinstance(spec, SimPolicy):
        return spec
    if str(spec) == "expert":
        return ExpertPolicy(track)
    return TorchPolicy.load(spec)
