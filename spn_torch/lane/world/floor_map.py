"""Top-down rasters of a track: distance to the centreline and a floor texture.

Built once per track on a 5 mm grid; the renderer looks every floor point up in them.
"""

from __future__ import annotations

import cv2
import numpy as np

from spn_torch.lane.world.geometry import densify
from spn_torch.lane.world.track import Track

MAP_RES = 0.005  # metres per cell of the distance raster
FAR = 1e3  # distance reported outside the raster (m)


class FloorMap:
    """Distance to ``track``'s centreline (OpenCV distance transform of the rasterized
    centreline) and a seeded smooth floor texture (zero mean, unit deviation), both
    ``(ny, nx)`` flattened, over the track's bounding box plus a margin."""

    def __init__(self, track: Track) -> None:
        tr = track
        margin = tr.lane_width / 2 + tr.band_width + 0.3
        lo = tr.centerline.min(0) - margin
        hi = tr.centerline.max(0) + margin
        nx, ny = np.ceil((hi - lo) / MAP_RES).astype(int) + 1
        dense = densify(tr.centerline, MAP_RES / 2)
        ij = np.round((dense - lo) / MAP_RES).astype(int)
        src = np.ones((ny, nx), np.uint8)
        src[ij[:, 1], ij[:, 0]] = 0
        dist = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float32) * MAP_RES
        rng = np.random.default_rng(12345)
        tex = rng.normal(0, 1, (ny, nx)).astype(np.float32)
        tex = cv2.GaussianBlur(tex, (0, 0), 6) * 6 + cv2.GaussianBlur(tex, (0, 0), 1.5) * 1.5
        tex /= tex.std() + 1e-9
        self.lo = lo
        self.shape = (ny, nx)
        self.dist = dist.ravel()
        self.texture = tex.ravel()

    @classmethod
    def of(cls, track: Track) -> "FloorMap":
        """The map of ``track``, built on first use and kept on the track (its geometry is fixed
        once built), so renderers of one track share it."""
        cached = track.__dict__.get("_floor_map")
        if cached is None:
            cached = track.__dict__["_floor_map"] = cls(track)
        return cached

    def lookup(self, wx: np.ndarray, wy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bilinear distance and nearest texture at world points (any equal shapes);
        outside the map the distance is ``FAR`` and the texture 0."""
        ny, nx = self.shape
        fx = (wx - self.lo[0]) / MAP_RES
        fy = (wy - self.lo[1]) / MAP_RES
        inside = (fx >= 0) & (fx < nx - 1) & (fy >= 0) & (fy < ny - 1)
        fx = np.where(inside, fx, 0.0)
        fy = np.where(inside, fy, 0.0)
        ix = fx.astype(np.int64)
        iy = fy.astype(np.int64)
        tx = (fx - ix).astype(np.float32)
        ty = (fy - iy).astype(np.float32)
        k = iy * nx + ix
        d = self.dist
        dist = (d[k] * (1 - tx) + d[k + 1] * tx) * (1 - ty) + (d[k + nx] * (1 - tx) + d[k + nx + 1] * tx) * ty
        dist = np.where(inside, dist, FAR)
        tex = np.where(inside, self.texture[k], 0.0)
        return dist, tex
