"""Tracks as JSON: ``{"name", "lane_width", "band_width", "marking", "crossings", "centerline"}``.

Reading checks that the track can be driven (:func:`~.track_checks.check_track`); every error
is a :class:`~.track_checks.TrackError` naming the file (or ``source``) and the field.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from spn_torch.lane.world.track import MARKINGS, Track
from spn_torch.lane.world.track_checks import TrackError, check_track, crossing_points

FIELDS = ("name", "lane_width", "band_width", "marking", "crossings", "centerline")


def track_to_dict(track: Track) -> dict[str, Any]:
    """The JSON form; ``crossings`` is counted from the centreline."""
    return {
        "name": track.name,
        "lane_width": float(track.lane_width),
        "band_width": float(track.band_width),
        "marking": track.marking,
        "crossings": int(len(crossing_points(track))),
        "centerline": np.round(track.centerline, 6).tolist(),
    }


def _positive(obj: dict, key: str, source: str) -> dict[str, float]:
    if key not in obj:
        return {}
    v = obj[key]
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not v > 0:
        raise TrackError(f"{source}: field {key!r} must be a positive number, got {v!r}")
    return {key: float(v)}


def track_from_dict(obj: Any, source: str = "<dict>") -> Track:
    """A checked :class:`Track` from its JSON form (see the module docstring)."""
    if not isinstance(obj, dict):
        raise TrackError(f"{source}: track JSON must be an object, got {type(obj).__name__}")
    if "centerline" not in obj:
        raise TrackError(f"{source}: missing required field 'centerline'")
    unknown = set(obj) - set(FIELDS)
    if unknown:
        raise TrackError(f"{source}: unknown field(s) {sorted(unknown)}; known: {list(FIELDS)}")
    try:
        pts = np.asarray(obj["centerline"], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TrackError(f"{source}: field 'centerline' must be a list of [x, y] numbers ({exc})") from None
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
        raise TrackError(f"{source}: field 'centerline' must be a list of >= 3 [x, y] pairs, got shape {pts.shape}")
    kw: dict[str, Any] = {**_positive(obj, "lane_width", source), **_positive(obj, "band_width", source)}
    marking = obj.get("marking", "edges")
    if marking not in MARKINGS:
        raise TrackError(f"{source}: field 'marking' must be one of {list(MARKINGS)}, got {marking!r}")
    crossings = obj.get("crossings", 0)
    if not isinstance(crossings, int) or isinstance(crossings, bool) or crossings < 0:
        raise TrackError(f"{source}: field 'crossings' must be a whole number >= 0, got {crossings!r}")
    name = obj.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise TrackError(f"{source}: field 'name' must be a string, got {name!r}")
    try:
        track = Track(pts, name=name, marking=marking, **kw)
    except ValueError as exc:
        raise TrackError(f"{source}: {exc}") from None
    if len(track.centerline) < 3:
        raise TrackError(f"{source}: field 'centerline' has fewer than 3 distinct points")
    check_track(track, source, crossings=crossings)
    return track


def read_track_json(path: str | Path) -> Track:
    """Load and check a track file; errors name the file and the field."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise TrackError(f"{path}: cannot read track file ({exc.strerror})") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TrackError(f"{path}: invalid JSON ({exc})") from None
    return track_from_dict(obj, source=str(path))
