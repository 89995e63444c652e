"""Track geometry: a closed centreline with lane and band widths, and its JSON form.

Conventions: metres and radians; x right, y up; heading counterclockwise from +x; a pose is
``[x, y, heading]``; arc length ``s`` runs along the centreline from its first point.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spn_torch.lane.world.geometry import wrap_angle

MARKINGS = ("edges", "centre_line")


@dataclass
class Track:
    """A closed track: centreline polyline plus lane and marking widths (metres).

    ``centerline``: ``(n, 2)`` points; the loop closes from the last point back to the
    first (do not repeat the first point). ``lane_width`` is the free lane between the
    inner edges of the two bands; ``band_width`` the width of each band. ``marking``:
    ``"edges"`` (a band along each lane edge) or ``"centre_line"`` (one line of width
    ``band_width`` on the centreline; the lane keeps its width, unmarked).
    """

    centerline: np.ndarray
    lane_width: float = 0.35
    band_width: float = 0.12
    name: str = "track"
    marking: str = "edges"

    def __post_init__(self) -> None:
        pts = np.asarray(self.centerline, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
            raise ValueError(f"Track centerline must have shape (n>=3, 2), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("Track centerline contains non-finite values")
        if np.allclose(pts[0], pts[-1]):
            pts = pts[:-1]
        seg = np.roll(pts, -1, axis=0) - pts
        seg_len = np.hypot(seg[:, 0], seg[:, 1])
        keep = seg_len > 1e-9
        pts, seg, seg_len = pts[keep], seg[keep], seg_len[keep]
        if not (self.lane_width > 0 and self.band_width > 0):
            raise ValueError("Track lane_width and band_width must be positive")
        if self.marking not in MARKINGS:
            raise ValueError(f"Track marking must be one of {list(MARKINGS)}, got {self.marking!r}")
        self.centerline = pts
        self._seg = seg
        self._seg_len = seg_len
        self._cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        self._seg_heading = np.arctan2(seg[:, 1], seg[:, 0])

    # ----- geometry -----------------------------------------------------------------

    @property
    def marked_width(self) -> float:
        """Width of the lane plus its markings (m): two parts of the track closer than this overlap."""
        return self.lane_width + (2 * self.band_width if self.marking == "edges" else 0.0)

    @property
    def length(self) -> float:
        """Total length of the closed centreline (m)."""
        return float(self._cum[-1])

    def point_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centreline point ``(..., 2)`` and tangent heading ``(...)`` at arc length ``s``."""
        s = np.mod(np.asarray(s, dtype=np.float64), self.length)
        i = np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, len(self._seg) - 1)
        frac = (s - self._cum[i]) / self._seg_len[i]
        xy = self.centerline[i] + frac[..., None] * self._seg[i]
        return xy, self._seg_heading[i]

    def pose_at(self, s: np.ndarray, d: np.ndarray = 0.0, heading_offset: np.ndarray = 0.0) -> np.ndarray:
        """Pose ``(..., 3)`` at arc length ``s``, lateral offset ``d`` (left positive) and
        heading ``tangent + heading_offset``."""
        s, d, h = np.broadcast_arrays(np.asarray(s, float), np.asarray(d, float), np.asarray(heading_offset, float))
        xy, tangent = self.point_at(s)
        normal = np.stack([-np.sin(tangent), np.cos(tangent)], axis=-1)
        xy = xy + d[..., None] * normal
        return np.concatenate([xy, wrap_angle(tangent + h)[..., None]], axis=-1)

    def project(
        self, xy: np.ndarray, heading: np.ndarray | None = None, heading_weight: float = 0.3
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest centreline point of each query point.

        ``xy``: ``(..., 2)``. Returns ``(s, d, tangent)``, each ``(...)``: arc length of the
        nearest point, signed lateral offset (positive = left of the tangent) and the
        tangent heading. With ``heading`` (``(...)``) given, segments are also penalized by
        ``heading_weight * (1 - |cos(heading - tangent)|)`` metres, which picks the branch the
        robot drives along where the track crosses itself (figure eight).
        """
        xy = np.asarray(xy, dtype=np.float64)
        shape = xy.shape[:-1]
        q = xy.reshape(-1, 2)
        hq = None if heading is None else np.broadcast_to(np.asarray(heading, float), shape).reshape(-1)
        out_s = np.empty(len(q))
        out_d = np.empty(len(q))
        out_t = np.empty(len(q))
        chunk = max(1, 2_000_000 // len(self._seg))
        for a in range(0, len(q), chunk):
            sl = slice(a, a + chunk)
            out_s[sl], out_d[sl], out_t[sl] = self._project_chunk(
                q[sl], None if hq is None else hq[sl], heading_weight
            )
        return out_s.reshape(shape), out_d.reshape(shape), out_t.reshape(shape)

    def project_near(self, xy: np.ndarray, s_near: np.ndarray, window: float = 0.6,
                     heading: np.ndarray | None = None, heading_weight: float = 0.3
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`project` among the segments within ``window`` metres of arc length ``s_near``
        only: the branch a robot known to be near ``s_near`` is on, where the track crosses
        itself (the simulator's :class:`~spn_torch.lane.sim.tracker.LaneTracker` rule, for many
        points at once). ``xy`` ``(n, 2)``, ``s_near`` and ``heading`` ``(n,)`` (``heading``
        weighted as in :meth:`project`); returns ``(s, d, tangent)``, each ``(n,)``."""
        q = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        s0 = np.broadcast_to(np.asarray(s_near, np.float64), (len(q),)) % self.length
        assert q.shape == (len(s0), 2), (q.shape, s0.shape)
        n = len(self._seg)
        k = int(min(n // 2, np.ceil(window / self._seg_len.mean())))
        i0 = np.clip(np.searchsorted(self._cum, s0, side="right") - 1, 0, n - 1)
        idx = (i0[:, None] + np.arange(-k, k + 1)[None]) % n  # (n_q, 2k+1) candidate segments
        rel = q[:, None] - self.centerline[idx]
        seg = self._seg[idx]
        u = np.clip((rel * seg).sum(-1) / self._seg_len[idx] ** 2, 0.0, 1.0)
        diff = rel - u[..., None] * seg
        dist = np.hypot(diff[..., 0], diff[..., 1])
        cost = dist
        if heading is not None:
            hq = np.broadcast_to(np.asarray(heading, np.float64), (len(q),))
            cost = dist + heading_weight * (1.0 - np.abs(np.cos(hq[:, None] - self._seg_heading[idx])))
        j = np.argmin(cost, axis=1)
        r = np.arange(len(q))
        jj = idx[r, j]
        cross = seg[r, j, 0] * diff[r, j, 1] - seg[r, j, 1] * diff[r, j, 0]
        d = np.where(cross >= 0, 1.0, -1.0) * dist[r, j]
        return self._cum[jj] + u[r, j] * self._seg_len[jj], d, self._seg_heading[jj]

    def _project_chunk(self, q: np.ndarray, hq: np.ndarray | None, w: float):
        rel = q[:, None, :] - self.centerline[None]  # (m, n, 2)
        u = np.einsum("mnk,nk->mn", rel, self._seg) / self._seg_len**2
        u = np.clip(u, 0.0, 1.0)
        diff = rel - u[..., None] * self._seg[None]
        dist = np.hypot(diff[..., 0], diff[..., 1])
        cost = dist
        if hq is not None:
            cost = dist + w * (1.0 - np.abs(np.cos(hq[:, None] - self._seg_heading[None])))
        j = np.argmin(cost, axis=1)
        r = np.arange(len(q))
        seg = self._seg[j]
        cross = seg[:, 0] * diff[r, j, 1] - seg[:, 1] * diff[r, j, 0]
        d = np.where(cross >= 0, 1.0, -1.0) * dist[r, j]
        s = self._cum[j] + u[r, j] * self._seg_len[j]
        return s, d, self._seg_heading[j]

    # ----- JSON (see :mod:`spn_torch.lane.world.track_json`) ----------------------

    def to_dict(self) -> dict[str, Any]:
        """The track as a JSON-able dict (the format :meth:`from_dict` reads)."""
        from spn_torch.lane.world.track_json import track_to_dict

        return track_to_dict(self)

    def to_json(self, path: str | Path) -> None:
        """Write the track as JSON: ``{"name", "lane_width", "band_width", "marking", "crossings",
        "centerline"}``."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def from_dict(cls, obj: Any, source: str = "<dict>") -> "Track":
        """A checked track from its JSON dict; :class:`TrackError` names ``source`` and the field."""
        from spn_torch.lane.world.track_json import track_from_dict

        return track_from_dict(obj, source)

    @classmethod
    def from_json(cls, path: str | Path) -> "Track":
        """Load a track written by :meth:`to_json` (or by hand). Errors name the file/field."""
        from spn_torch.lane.world.track_json import read_track_json

        return read_track_json(path)
