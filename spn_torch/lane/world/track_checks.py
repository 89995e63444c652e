"""Is a track drivable? Crossings, overlapping lanes and lanes narrower than the robot.

A track file can describe a loop that crosses itself, or brings two parts of the lane so close
that their markings merge, or has a lane the robot does not fit in; each gets a
:class:`TrackError` naming the source and the field at fault. An intentional crossing (the
paper's figure eight) is declared with the track's ``crossings`` count.
"""

from __future__ import annotations

import math

import numpy as np

from spn_torch.lane.world.constants import ROBOT_WIDTH
from spn_torch.lane.world.track import Track


class TrackError(ValueError):
    """A track that cannot be driven or read; the message names the source and the field."""


def segment_crossings(pts: np.ndarray, chunk: int = 512) -> np.ndarray:
    """Crossings of a closed polyline ``(n, 2)``: ``(k, 2)`` int pairs ``i < j`` of segments
    ``pts[i] -> pts[i+1]`` and ``pts[j] -> pts[j+1]`` that meet (neighbours, which share an end
    point, excluded). Each segment is taken half-open, without its end point, so a crossing
    through a shared vertex counts once. Pairs whose bounding boxes (grown by 1 um, more than
    the parameter tolerance moves an end) are apart are skipped before the exact test."""
    assert pts.ndim == 2 and pts.shape[1] == 2, pts.shape
    a, b = pts, np.roll(pts, -1, axis=0)
    n = len(pts)
    lo_xy, hi_xy = np.minimum(a, b) - 1e-6, np.maximum(a, b) + 1e-6  # (n, 2) segment boxes
    found = []
    for lo in range(0, n, chunk):  # blocks of rows keep the (rows, n) masks small
        i = np.arange(lo, min(n, lo + chunk))
        near = ((lo_xy[i, None, 0] <= hi_xy[None, :, 0]) & (lo_xy[None, :, 0] <= hi_xy[i, None, 0])
                & (lo_xy[i, None, 1] <= hi_xy[None, :, 1]) & (lo_xy[None, :, 1] <= hi_xy[i, None, 1]))
        near &= np.arange(n)[None] > i[:, None] + 1  # j > i, neighbours excluded (the wrap pair below)
        ii, jj = np.nonzero(near)
        ii = i[ii]
        keep = (jj - ii) < n - 1
        ii, jj = ii[keep], jj[keep]
        p, r = a[ii], b[ii] - a[ii]  # (c, 2)
        q, s = a[jj], b[jj] - a[jj]
        denom = r[:, 0] * s[:, 1] - r[:, 1] * s[:, 0]
        qp = q - p
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (qp[:, 0] * s[:, 1] - qp[:, 1] * s[:, 0]) / denom
            u = (qp[:, 0] * r[:, 1] - qp[:, 1] * r[:, 0]) / denom
        e = 1e-9  # parameter tolerance: a crossing through a vertex shows up as t or u just below 0
        hit = (np.abs(denom) > 1e-12) & (t >= -e) & (t < 1 - e) & (u >= -e) & (u < 1 - e)
        found.append(np.stack([ii[hit], jj[hit]], 1))
    return np.concatenate(found) if found else np.zeros((0, 2), np.int64)


def crossing_points(track: Track) -> np.ndarray:
    """``(k, 2)`` points where the centreline crosses itself."""
    pts = track.centerline
    pairs = segment_crossings(pts)
    if not len(pairs):
        return np.zeros((0, 2))
    nxt = np.roll(pts, -1, axis=0)
    p, r = pts[pairs[:, 0]], nxt[pairs[:, 0]] - pts[pairs[:, 0]]
    q, s = pts[pairs[:, 1]], nxt[pairs[:, 1]] - pts[pairs[:, 1]]
    denom = r[:, 0] * s[:, 1] - r[:, 1] * s[:, 0]
    t = ((q - p)[:, 0] * s[:, 1] - (q - p)[:, 1] * s[:, 0]) / denom
    return p + t[:, None] * r


def closest_approach(track: Track, exclude: np.ndarray | None = None) -> tuple[float, np.ndarray] | None:
    """The closest two parts of the centreline that are not neighbours along it.

    Points every ``marked_width / 4`` along the loop are compared; a pair counts when it is
    more than ``pi / 2 * marked_width`` apart along the loop (so a U-turn of the lane's own
    width does not count, a lane folding back onto itself does). Pairs with both points within
    ``1.5 * marked_width`` of a point in ``exclude`` ``(k, 2)`` (declared crossings) are
    skipped. Returns ``(distance, midpoint (2,))`` or None when no pair counts.
    """
    w = track.marked_width
    step = w / 4
    s = np.arange(0.0, track.length, step)
    xy, _ = track.point_at(s)
    diff = xy[:, None] - xy[None]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    along = np.abs(s[:, None] - s[None])
    along = np.minimum(along, track.length - along)
    counts = along > math.pi / 2 * w + step
    if exclude is not None and len(exclude):
        near = (np.hypot(*(xy[:, None] - exclude[None]).transpose(2, 0, 1)) < 1.5 * w).any(1)  # (m,)
        counts &= ~(near[:, None] & near[None])
    if not counts.any():
        return None
    dist = np.where(counts, dist, np.inf)
    k = int(np.argmin(dist))
    i, j = divmod(k, len(s))
    return float(dist[i, j]), (xy[i] + xy[j]) / 2


def check_track(track: Track, source: str = "track", crossings: int = 0, robot_width: float = ROBOT_WIDTH) -> None:
    """Raise :class:`TrackError` if ``track`` cannot be driven: a lane narrower than the robot
    (field ``lane_width``), a centreline that crosses itself other than ``crossings`` times,
    or two parts of the lane whose markings overlap (field ``centerline``)."""
    if track.lane_width < robot_width:
        raise TrackError(f"{source}: field 'lane_width' {track.lane_width:g} m is narrower than the robot "
                         f"({robot_width:g} m)")
    pts = crossing_points(track)
    if len(pts) != crossings:
        where = ", ".join(f"({x:.2f}, {y:.2f})" for x, y in pts[:5])
        if len(pts) > crossings:
            hint = f"; declare intentional crossings with \"crossings\": {len(pts)}" if crossings == 0 else ""
            raise TrackError(f"{source}: field 'centerline' crosses itself {len(pts)} time(s) at {where}"
                             f" (declared: {crossings}){hint}")
        raise TrackError(f"{source}: field 'crossings' declares {crossings} crossing(s), the centreline has "
                         f"{len(pts)}" + (f" at {where}" if where else ""))
    near = closest_approach(track, exclude=pts)
    if near is not None and near[0] < track.marked_width:
        (x, y), w = near[1], track.marked_width
        raise TrackError(f"{source}: field 'centerline' brings two parts of the track within {near[0]:.2f} m of "
                         f"each other near ({x:.2f}, {y:.2f}); their lanes and markings ({w:.2f} m wide) overlap")
