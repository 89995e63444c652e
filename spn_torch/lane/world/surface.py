"""The colour of the floor and its markings at every floor point, before lighting.

Markings follow the track's ``marking``: two edge bands (``lane_width / 2 <= dist <=
lane_width / 2 + band_width``) or one centre line (``dist <= band_width / 2``). The floor is
its colour modulated by the track's smooth stain texture and, per frame, a pattern computed
from the world coordinates: wooden planks (boards of random brightness with seams and grain)
or tiles (grout lines).
"""

from __future__ import annotations

import numpy as np

from spn_torch.lane.world.appearance import FLOOR_PATTERNS
from spn_torch.lane.world.camera import FloorHits
from spn_torch.lane.world.track import Track

PLANKS, TILES = FLOOR_PATTERNS.index("planks"), FLOOR_PATTERNS.index("tiles")


def _hash(x: np.ndarray) -> np.ndarray:
    """Deterministic pseudo-random values in [0, 1) of float64 ``x`` (any shape)."""
    return np.modf(np.abs(np.sin(x * 12.9898 + 78.233) * 43758.5453))[0]


def marking_mask(track: Track, dist: np.ndarray) -> np.ndarray:
    """True where a floor point at ``dist`` (m, any shape) from the centreline is marked."""
    if track.marking == "centre_line":
        band = dist <= track.band_width / 2
    else:
        inner = track.lane_width / 2
        band = (dist >= inner) & (dist <= inner + track.band_width)
    return band


def _plank_pattern(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Boards 6 widths long, staggered per row, of random brightness with grain; seams -2."""
    row = np.floor(p)
    shift = _hash(row) * 6.0
    along = (q + shift) / 6.0
    board = np.floor(along)
    value = 2.0 * _hash(row * 7.13 + board * 1.37) - 1.0 + 0.25 * np.sin(q * 9.0 + 6.0 * shift)
    return np.where((p - row < 0.05) | (along - board < 0.01), -2.0, value)


def _tile_pattern(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Square tiles of slightly different brightness; grout lines -2."""
    row, col = np.floor(p), np.floor(q)
    value = 0.5 * (2.0 * _hash(row * 3.17 + col * 11.3) - 1.0)
    return np.where((p - row < 0.06) | (q - col < 0.06), -2.0, value)


def floor_pattern(A: dict[str, np.ndarray], hits: FloorHits, frames: np.ndarray) -> np.ndarray:
    """Pattern value ``(len(frames), P)`` (about -1..1, seams / grout -2) of the chosen
    ``frames`` (indices), from their world coordinates in units of ``pattern_scale`` along
    and across ``pattern_angle``."""
    out = np.zeros((len(frames), hits.wx.shape[1]), np.float32)
    for code, pattern in ((PLANKS, _plank_pattern), (TILES, _tile_pattern)):
        sel = np.flatnonzero(A["floor_pattern"][frames] == code)
        if not len(sel):
            continue
        f = frames[sel]
        ang = A["pattern_angle"][f, None].astype(np.float64)
        scale = A["pattern_scale"][f, None].astype(np.float64)
        wx, wy = hits.wx[f], hits.wy[f]
        p = (wx * np.cos(ang) + wy * np.sin(ang)) / scale
        q = (-wx * np.sin(ang) + wy * np.cos(ang)) / scale
        out[sel] = pattern(p, q)
    return out


def surface_colour(track: Track, A: dict[str, np.ndarray], dist: np.ndarray, tex: np.ndarray,
                   hits: FloorHits | None = None) -> np.ndarray:
    """BGR ``(n, P, 3)`` float32 of floor points at distance ``dist`` ``(n, P)`` from the
    centreline with texture value ``tex`` ``(n, P)``; ``A`` holds the stacked appearances,
    ``hits`` the floor points (needed for frames with a floor pattern)."""
    col = lambda key: A[key][:, None]  # noqa: E731  (n, 1) broadcasting helper
    band = marking_mask(track, dist)[..., None]
    gain = 1 + col("texture") * tex
    patterned = np.flatnonzero((A["floor_pattern"] > 0) & (A["pattern_contrast"] > 0))
    if len(patterned) and hits is not None:
        gain[patterned] += A["pattern_contrast"][patterned, None] * floor_pattern(A, hits, patterned)
    floor = A["floor_bgr"][:, None, :] * gain[..., None]
    paper = A["band_bgr"][:, None, :] * (1 + 0.02 * tex)[..., None]
    return np.where(band, paper, floor)
