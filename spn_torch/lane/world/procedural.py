"""Procedural track shapes with the corners a real paper track has.

Kinds (each a closed centreline; the lane and band widths come from the caller):

* ``smooth``: the gentle star-shaped loop of :func:`~.shapes.random_track` (curvature radii
  above ~0.45 m);
* ``blocks``: the outline of a column "skyline" on a grid of ``cell`` metres: 90-degree
  corners turning both ways, one-cell fingers (hairpins: two left turns a cell apart) and
  notches (two right turns), steps (S-bends);
* ``polygon``: a random star-shaped polygon of 5-8 vertices: corners of 20-95 degrees either
  way;
* ``wavy``: a loop whose radius oscillates 3-7 times round (alternating S-bends, like the
  paper's mountain track);
* ``crossing``: a loop that crosses itself once (a figure eight of two unequal lobes), the
  branches meeting at an angle drawn from ``crossing_angle`` (degrees). The camera sees the
  other branch's markings cut across the lane there; the expert drives straight on. The only
  kind with a crossing: :func:`procedural_track` checks it with ``crossings=1`` (a user's track
  file must declare its crossings, see :mod:`.track_checks`).

Corners of ``blocks`` and ``polygon`` are left sharp with probability ``sharp_prob``, else
rounded to a radius drawn from ``corner_radius`` (shrunk where the edges are too short).
"""

from __future__ import annotations

import math

import numpy as np

from spn_torch.lane.world.geometry import densify
from spn_torch.lane.world.shapes import random_track
from spn_torch.lane.world.track import Track
from spn_torch.lane.world.track_checks import TrackError, check_track

KINDS = ("smooth", "blocks", "polygon", "wavy", "crossing")
CROSSING_KINDS = ("crossing",)  # kinds whose centreline crosses itself once
STEP = 0.02  # metres between centreline points
MIN_CELL = 0.75  # blocks: narrowest finger / notch (m), wider than the robot's 0.3 m turn radius x 2


def fillet(vertices: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Closed polyline ``(k, 2)`` with vertex ``i`` replaced by a circular arc of radius
    ``radii[i]`` (0: kept sharp), tangent to both edges; arcs use at most half of each edge.
    Returns points ``(m, 2)`` at most ``STEP`` apart."""
    assert vertices.ndim == 2 and vertices.shape[1] == 2 and len(radii) == len(vertices)
    prev, nxt = np.roll(vertices, 1, axis=0), np.roll(vertices, -1, axis=0)
    d_in, d_out = vertices - prev, nxt - vertices
    len_in, len_out = np.hypot(*d_in.T), np.hypot(*d_out.T)
    u_in, u_out = d_in / len_in[:, None], d_out / len_out[:, None]
    turn = np.arctan2(u_in[:, 0] * u_out[:, 1] - u_in[:, 1] * u_out[:, 0], (u_in * u_out).sum(1))  # (k,) signed
    tangent = np.minimum(radii * np.tan(np.abs(turn) / 2), 0.5 * np.minimum(len_in, len_out))
    out = []
    for i, v in enumerate(vertices):  # a handful of corners per track: building, not a hot path
        if tangent[i] < 1e-6 or abs(turn[i]) < 1e-6:
            out.append(v[None])
            continue
        r = tangent[i] / math.tan(abs(turn[i]) / 2)
        start = v - u_in[i] * tangent[i]
        side = math.copysign(1.0, turn[i])  # +1: left turn, centre to the left of the edge
        normal = np.array([-u_in[i, 1], u_in[i, 0]]) * side
        centre = start + normal * r
        a0 = math.atan2(*(start - centre)[::-1])
        n = max(2, int(math.ceil(abs(turn[i]) * r / STEP)))
        ang = a0 + side * np.abs(turn[i]) * np.arange(n + 1) / n
        out.append(centre + r * np.stack([np.cos(ang), np.sin(ang)], 1))
    return densify(np.concatenate(out), STEP)


def _corner_radii(k: int, rng: np.random.Generator, sharp_prob: float,
                  corner_radius: tuple[float, float]) -> np.ndarray:
    """Radius per corner ``(k,)``: 0 (sharp) with probability ``sharp_prob``, else uniform in ``corner_radius``."""
    radii = rng.uniform(corner_radius[0], corner_radius[1], k)
    return np.where(rng.random(k) < sharp_prob, 0.0, radii)


def blocks_outline(rng: np.random.Generator, cell: float) -> np.ndarray:
    """Vertices ``(k, 2)``, counterclockwise, of a skyline of 3-5 columns ``cell`` wide: column
    ``i`` spans heights ``[-b_i, h_i]`` cells (``h_i`` 1-3, ``b_i`` 0-2), so the outline is
    simple and every step between columns is a pair of 90-degree corners."""
    m = int(rng.integers(3, 6))
    top, bottom = rng.integers(1, 4, m), -rng.integers(0, 3, m)
    pts = [(0, bottom[0])]
    for i in range(m):  # along the bottom, left to right
        if i and bottom[i] != bottom[i - 1]:
            pts.append((i, bottom[i]))
        pts.append((i + 1, bottom[i]))
    for i in range(m - 1, -1, -1):  # along the top, right to left
        if i == m - 1 or top[i] != top[i + 1]:
            pts.append((i + 1, top[i]))
        pts.append((i, top[i]))
    v = np.array(pts, dtype=np.float64)
    keep = np.ones(len(v), bool)  # drop vertices on a straight line
    prev, nxt = np.roll(v, 1, axis=0), np.roll(v, -1, axis=0)
    cross = (v - prev)[:, 0] * (nxt - v)[:, 1] - (v - prev)[:, 1] * (nxt - v)[:, 0]
    keep &= np.abs(cross) > 1e-9
    return v[keep] * cell


def polygon_outline(rng: np.random.Generator, size: float, max_turn: float = math.radians(95)) -> np.ndarray:
    """Vertices ``(k, 2)`` of a star-shaped polygon of 5-8 vertices about ``size`` metres
    across, redrawn until every corner turns at most ``max_turn`` and every edge is at least
    0.6 m."""
    for _ in range(200):
        k = int(rng.integers(5, 9))
        ang = (np.arange(k) + rng.uniform(-0.3, 0.3, k)) * 2 * np.pi / k + rng.uniform(0, 2 * np.pi)
        r = size / 2 * rng.uniform(0.55, 1.0, k)
        v = np.stack([r * np.cos(ang), r * np.sin(ang)], 1)
        d_in, d_out = v - np.roll(v, 1, axis=0), np.roll(v, -1, axis=0) - v
        turn = np.arctan2(d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0], (d_in * d_out).sum(1))
        if np.abs(turn).max() <= max_turn and np.hypot(*d_out.T).min() >= 0.6:
            return v
    raise RuntimeError("no polygon met the corner limits in 200 draws")


def wavy_centerline(rng: np.random.Generator, min_radius: float = 0.35) -> np.ndarray:
    """Points ``(n, 2)`` of a loop ``r(t) = R (1 + a cos(k t + phi))``, ``k`` 3-7, with the
    amplitude lowered until the tightest curve has a radius of at least ``min_radius``."""
    R = rng.uniform(1.3, 2.0)
    k = int(rng.integers(3, 8))
    phi = rng.uniform(0, 2 * np.pi)
    a = rng.uniform(0.08, 0.2)
    t = np.linspace(0, 2 * np.pi, 900, endpoint=False)
    for _ in range(30):
        r = R * (1 + a * np.cos(k * t + phi))
        pts = np.stack([r * np.cos(t), r * np.sin(t)], 1)
        d1 = (np.roll(pts, -1, 0) - np.roll(pts, 1, 0)) / 2
        d2 = np.roll(pts, -1, 0) - 2 * pts + np.roll(pts, 1, 0)
        curv = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.hypot(*d1.T) ** 3
        if 1 / curv.max() >= min_radius:
            break
        a *= 0.85
    return pts * np.array([1.0, rng.uniform(0.7, 1.0)])


def crossing_centerline(rng: np.random.Generator, angle_deg: tuple[float, float] = (60.0, 120.0)) -> np.ndarray:
    """Points ``(n, 2)`` ~``STEP`` apart of a figure eight crossing itself once at the origin,
    starting an eighth of the loop after the crossing (in a lobe, as the paper's track 1).

    ``x = a sin t (1 + e cos t)``, ``y = b sin t cos t``: half length ``a`` 1.5-2.5 m, lobe
    asymmetry ``e`` within +-0.2 (one lobe longer), ``b = a tan((180 - phi) / 2)`` so that for
    ``e = 0`` the two driving directions through the crossing are ``phi`` degrees apart (90:
    right angles, the paper's figure eight; below 90 tall lobes, above 90 flat ones), ``phi``
    drawn from ``angle_deg``."""
    a = rng.uniform(1.5, 2.5)
    phi = math.radians(rng.uniform(angle_deg[0], angle_deg[1]))
    b = a * math.tan((math.pi - phi) / 2)
    e = rng.uniform(-0.2, 0.2)
    t = np.linspace(0, 2 * np.pi, 2000, endpoint=False) + np.pi / 4
    pts = np.stack([a * np.sin(t) * (1 + e * np.cos(t)), b * np.sin(t) * np.cos(t)], 1)
    return densify(pts, STEP)


def _rotate(pts: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    rot = rng.uniform(0, 2 * np.pi)
    c, s = math.cos(rot), math.sin(rot)
    pts = pts @ np.array([[c, s], [-s, c]])
    return pts - pts.mean(0)


def procedural_track(kind: str, rng: np.random.Generator, lane_width: float, band_width: float,
                     marking: str = "edges", sharp_prob: float = 0.5,
                     corner_radius: tuple[float, float] = (0.3, 0.6), tries: int = 20,
                     crossing_angle: tuple[float, float] = (60.0, 120.0)) -> Track:
    """A checked random track of ``kind`` (see the module docstring); shapes whose lanes would
    overlap are redrawn (up to ``tries`` times). ``crossing_angle`` (degrees): range of the
    ``crossing`` kind's crossing angle."""
    if kind not in KINDS:
        raise ValueError(f"unknown track kind {kind!r}; expected one of {list(KINDS)}")
    marked = lane_width + (2 * band_width if marking == "edges" else 0.0)
    for _ in range(tries):
        if kind == "smooth":
            pts = random_track(rng).centerline
        elif kind == "blocks":
            lo = max(MIN_CELL, marked + 0.15)
            v = blocks_outline(rng, rng.uniform(lo, lo + 0.45))
            pts = fillet(v, _corner_radii(len(v), rng, sharp_prob, corner_radius))
        elif kind == "polygon":
            v = polygon_outline(rng, rng.uniform(2.8, 4.5))
            pts = fillet(v, _corner_radii(len(v), rng, sharp_prob, corner_radius))
        elif kind == "crossing":
            pts = crossing_centerline(rng, crossing_angle)
        else:
            pts = wavy_centerline(rng)
        track = Track(_rotate(pts, rng), lane_width, band_width, name=kind, marking=marking)
        try:
            check_track(track, f"procedural {kind} track", crossings=int(kind in CROSSING_KINDS))
        except TrackError:
            continue
        return track
    raise RuntimeError(f"no {kind} track without overlapping lanes in {tries} draws "
                       f"(lane {lane_width:g} m, band {band_width:g} m)")
