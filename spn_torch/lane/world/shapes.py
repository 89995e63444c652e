"""Track shapes: the smooth procedural loops of the data generator and the named circuits."""

from __future__ import annotations

import math

import numpy as np

from spn_torch.lane.world.geometry import densify
from spn_torch.lane.world.track import Track


def random_track(seed: int | np.random.Generator, lane_width: float | None = None) -> Track:
    """A smooth random closed loop (star-shaped, so never self-intersecting).

    Radius ``r(t) = R (1 + sum_k a_k cos(k t + phi_k))`` for k = 2..4, stretched along a
    random axis; curvature radii stay above ~0.45 m.
    """
    rng = np.random.default_rng(seed)
    R = rng.uniform(1.2, 2.0)
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    r = np.ones_like(t)
    for k, amax in ((2, 0.18), (3, 0.08), (4, 0.04)):
        r += rng.uniform(0, amax) * np.cos(k * t + rng.uniform(0, 2 * np.pi))
    pts = np.stack([r * np.cos(t), r * np.sin(t)], axis=1) * R
    pts *= np.array([1.0, rng.uniform(0.65, 1.0)])
    rot = rng.uniform(0, 2 * np.pi)
    c, s = math.cos(rot), math.sin(rot)
    pts = pts @ np.array([[c, s], [-s, c]])
    lw = rng.uniform(0.30, 0.40) if lane_width is None else lane_width
    return Track(pts, lane_width=lw, band_width=rng.uniform(0.08, 0.16), name="random")


def square_track(side: float = 2.4, lane_width: float = 0.35, band_width: float = 0.12) -> Track:
    """A square circuit with sharp 90-degree corners, driven counterclockwise."""
    h = side / 2
    pts = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
    return Track(densify(pts, 0.02), lane_width, band_width, name="square")


def figure_eight_track(size: float = 2.0, lane_width: float = 0.35, band_width: float = 0.12) -> Track:
    """An infinity-shaped track (lemniscate of Gerono) crossing itself at right angles."""
    t = np.linspace(0, 2 * np.pi, 600, endpoint=False)
    pts = np.stack([size * np.sin(t), size * np.sin(t) * np.cos(t)], axis=1)
    return Track(pts, lane_width, band_width, name="figure_eight")


def mountain_track(radius: float = 1.6, lane_width: float = 0.26, band_width: float = 0.08) -> Track:
    """A serpentine loop of steep alternating curves (radii ~0.3-0.4 m) with a narrow lane."""
    t = np.linspace(0, 2 * np.pi, 900, endpoint=False)
    r = radius + 0.25 * np.cos(5 * t)
    pts = np.stack([r * np.cos(t), r * np.sin(t)], axis=1)
    return Track(pts, lane_width, band_width, name="mountain")


NAMED_TRACKS = {"square": square_track, "figure_eight": figure_eight_track, "mountain": mountain_track}
