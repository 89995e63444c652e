"""The colour of the floor and its markings at every floor point, before lighting."""

from __future__ import annotations

import numpy as np

from spn_torch.lane.world.track import Track


def surface_colour(track: Track, A: dict[str, np.ndarray], dist: np.ndarray, tex: np.ndarray) -> np.ndarray:
    """BGR ``(n, P, 3)`` float32 of floor points at distance ``dist`` ``(n, P)`` from the
    centreline with texture value ``tex`` ``(n, P)``; ``A`` holds the stacked appearances.

    The white bands cover ``lane_width / 2 <= dist <= lane_width / 2 + band_width``; the
    texture modulates the floor by ``texture`` and the paper by 2 %.
    """
    col = lambda key: A[key][:, None]  # noqa: E731  (n, 1) broadcasting helper
    inner = track.lane_width / 2
    band = (dist >= inner) & (dist <= inner + track.band_width)
    band = band.astype(np.float32)[..., None]
    floor = A["floor_bgr"][:, None, :] * (1 + col("texture") * tex)[..., None]
    paper = A["band_bgr"][:, None, :] * (1 + 0.02 * tex)[..., None]
    return floor * (1 - band) + paper * band
