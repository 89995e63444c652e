"""The policy in its own thread, fed one frame at a time through a queue (the robot's arrangement)."""

from __future__ import annotations

import queue
import threading
import time
from typing import Any

import numpy as np

from spn_torch.lane.sim.policies import PolicyError, SimPolicy


class PolicyWorker:
    """Runs a policy in its own thread; ``decide`` sends one frame through a queue and waits.

    Each answer comes with the call's real compute time (seconds). An exception in the policy
    or no answer within ``timeout`` seconds becomes a :class:`PolicyError`; the answer itself
    is checked by the decision rule (:func:`deploy.decision.check_probs`).
    """

    def __init__(self, policy: SimPolicy, timeout: float = 60.0) -> None:
        self.policy, self.timeout = policy, timeout
        self._in: queue.Queue = queue.Queue(maxsize=1)
        self._out: queue.Queue = queue.Queue(maxsize=1)
        self._thread = threading.Thread(target=self._loop, name=f"policy-{policy.name}", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while True:
            item = self._in.get()
            if item is None:
                return
            t0 = time.perf_counter()
            try:
                out: Any = self.policy.answer(*item)
            except Exception as exc:  # noqa: BLE001 - forwarded to the simulator thread
                out = exc
            self._out.put((out, time.perf_counter() - t0))

    def ask(self, frame: np.ndarray | None, pose: np.ndarray, evidence: bool = False) -> tuple[Any, float | None, float]:
        """``frame`` ``(45, 80, 3)`` uint8 (or None), ``pose`` ``(3,)`` -> (the policy's answer,
        as it gave it, for ``(1, 3)`` probabilities; log P(frame) or None; real seconds)."""
        self._in.put((None if frame is None else frame[None], pose[None], evidence))
        try:
            out, seconds = self._out.get(timeout=self.timeout)
        except queue.Empty:
            raise PolicyError(f"policy {self.policy.name!r} gave no answer within {self.timeout:g} s") from None
        if isinstance(out, Exception):
            raise PolicyError(f"policy {self.policy.name!r} raised {type(out).__name__}: {out}")
        probs, log_px = out
        return probs, _first(log_px, self.policy.name), seconds

    def close(self) -> None:
        try:
            self._in.put(None, timeout=1.0)
        except queue.Full:
            pass  # a hung policy: the daemon thread dies with the process


def _first(log_px: Any, name: str) -> float | None:
    """log P(frame) of the one frame, or None; an answer that is not one number is a :class:`PolicyError`."""
    if log_px is None:
        return None
    arr = np.asarray(log_px, dtype=np.float64).reshape(-1)
    if arr.shape != (1,):
        raise PolicyError(f"policy {name!r} returned {arr.size} values of log P(frame) for one frame")
    return float(arr[0])


def calibrate(worker: PolicyWorker, frame: np.ndarray | None, pose: np.ndarray, calls: int,
              evidence: bool = False) -> float:
    """Median real seconds of ``calls`` policy calls on one frame (after 3 warm-up calls)."""
    times = [worker.ask(frame, pose, evidence)[2] for _ in range(3 + max(1, calls))]
    return float(np.median(times[3:]))
