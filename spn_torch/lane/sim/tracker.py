"""Where the robot is on the track: the nearest centreline point and the progress along it."""

from __future__ import annotations

import math

import numpy as np

from spn_torch.lane.world.track import Track


class LaneTracker:
    """Arc length and signed lateral offset of the robot, searched near the last position.

    A window of ``window`` metres of centreline either side of the previous nearest segment
    keeps the robot on its own branch where the track crosses itself and costs far less than
    a global :meth:`Track.project`.
    """

    def __init__(self, track: Track, pose: np.ndarray, window: float = 0.6) -> None:
        pts = track.centerline
        self.pts, self.seg = pts, np.roll(pts, -1, axis=0) - pts
        self.seg_len2 = (self.seg**2).sum(1)
        self.cum = np.concatenate([[0.0], np.cumsum(np.sqrt(self.seg_len2))])[:-1]
        n = len(pts)
        w = int(min(n // 2, math.ceil(window / float(np.sqrt(self.seg_len2).mean()))))
        self.offsets = np.arange(-w, w + 1)
        s, _, _ = track.project(pose[None, :2], heading=pose[None, 2])
        self.index = int(np.clip(np.searchsorted(self.cum, s[0], side="right") - 1, 0, n - 1))

    def update(self, xy: np.ndarray) -> tuple[float, float]:
        """``xy`` ``(2,)`` -> ``(s, d)``: arc length and offset (left positive) of the nearest point."""
        idx = (self.index + self.offsets) % len(self.pts)
        rel = xy[None] - self.pts[idx]
        seg = self.seg[idx]
        u = np.clip((rel * seg).sum(1) / self.seg_len2[idx], 0.0, 1.0)
        diff = rel - u[:, None] * seg
        dist2 = (diff**2).sum(1)
        j = int(np.argmin(dist2))
        self.index = int(idx[j])
        cross = seg[j, 0] * diff[j, 1] - seg[j, 1] * diff[j, 0]
        d = math.copysign(math.sqrt(dist2[j]), cross if cross != 0 else 1.0)
        return float(self.cum[self.index] + u[j] * math.sqrt(self.seg_len2[self.index])), d


class Odometer:
    """Signed progress along the centreline (m) from successive arc lengths.

    A step whose arc length jumps by more than ``max_jump`` is not counted: the nearest point
    jumped across the loop (the robot is lost, or cut across at a crossing).
    """

    def __init__(self, track_length: float, s0: float, max_jump: float) -> None:
        self.length, self.s_prev, self.max_jump = track_length, s0, max_jump
        self.progress = 0.0

    def update(self, s: float) -> float:
        """Add the step to arc length ``s``; returns the progress so far."""
        ds = (s - self.s_prev + self.length / 2) % self.length - self.length / 2
        if abs(ds) <= self.max_jump:
            self.progress += ds
        self.s_prev = s
        return self.progress
