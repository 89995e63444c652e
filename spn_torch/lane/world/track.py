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


@dataclass
class Track:
    """A closed track: centreline polyline plus lane and marking widths (metres).

    ``centerline``: ``(n, 2)`` points; the loop closes from the last point back to the
    first (do not repeat the first point). ``lane_width`` is the free lane between the
    inner edges of the two white bands; ``band_width`` the width of each band.
    """

    centerline: np.ndarray
    lane_width: float = 0.35
    band_width: float = 0.12
    name: str = "track"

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
        self.centerline = pts
        self._seg = seg
        self._seg_len = seg_len
        self._cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        self._seg_heading = np.arctan2(seg[:, 1], seg[:, 0])

    # ----- geometry -----------------------------------------------------------------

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

    # ----- JSON -----------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "lane_width": float(self.lane_width),
            "band_width": float(self.band_width),
            "centerline": np.round(self.centerline, 6).tolist(),
        }

    def to_json(self, path: str | Path) -> None:
        """Write the track as JSON: ``{"name", "lane_width", "band_width", "centerline"}``."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def from_dict(cls, obj: Any, source: str = "<dict>") -> "Track":
        if not isinstance(obj, dict):
            raise ValueError(f"{source}: track JSON must be an object, got {type(obj).__name__}")
        if "centerline" not in obj:
            raise ValueError(f"{source}: missing required field 'centerline'")
        unknown = set(obj) - {"name", "lane_width", "band_width", "centerline"}
        if unknown:
            raise ValueError(f"{source}: unknown field(s) {sorted(unknown)}")
        try:
            pts = np.asarray(obj["centerline"], dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: field 'centerline' must be a list of [x, y] numbers ({exc})") from None
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
            raise ValueError(f"{source}: field 'centerline' must be a list of >= 3 [x, y] pairs, got shape {pts.shape}")
        kw: dict[str, Any] = {}
        for key in ("lane_width", "band_width"):
            if key in obj:
                v = obj[key]
                if not isinstance(v, (int, float)) or isinstance(v, bool) or not v > 0:
                    raise ValueError(f"{source}: field {key!r} must be a positive number, got {v!r}")
                kw[key] = float(v)
        name = obj.get("name", Path(source).stem)
        if not isinstance(name, str):
            raise ValueError(f"{source}: field 'name' must be a string, got {name!r}")
        try:
            return cls(pts, name=name, **kw)
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None

    @classmethod
    def from_json(cls, path: str | Path) -> "Track":
        """Load a track written by :meth:`to_json` (or by hand). Errors name the file/field."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ValueError(f"{path}: cannot read track file ({exc.strerror})") from None
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: invalid JSON ({exc})") from None
        return cls.from_dict(obj, source=str(path))
