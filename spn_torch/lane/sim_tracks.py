"""Tracks for the closed-loop simulator: the paper's three tracks, procedural tracks, user files.

A track is data. Three ways to give one (see docs/simulator.md):

* a registered name: ``square`` (the paper's Track 0, a square circuit with 90-degree
  corners; alias ``track0`` / ``0``), ``figure_eight`` (Track 1, an infinity-shaped circuit
  crossing itself; ``track1`` / ``infinity`` / ``1``), ``mountain`` (Track 2, steep
  alternating curves with a narrow lane; ``track2`` / ``2``); ``random:SEED`` (a smooth
  procedural loop), ``world:SEED`` (a track drawn from the training worlds: any kind, lane,
  band and marking) or ``KIND:SEED`` with a kind of :mod:`spn_torch.lane.world.procedural`
  (``smooth``, ``blocks``, ``polygon``, ``wavy``); the ``world`` / ``KIND`` tracks are seeded
  apart from the training data's, so they are held out;
* a JSON file with a centreline polyline, ``{"name", "lane_width", "band_width", "marking",
  "crossings", "centerline": [[x, y], ...]}`` (the format of :meth:`Track.to_json`);
* a JSON file (or dict) of pieces, ``{"name", "lane_width", "band_width", "marking",
  "crossings", "start": [x, y, heading_deg], "pieces": [{"straight": metres}, {"arc": radius,
  "angle": degrees}, ...]}`` (positive angle = turn left). The pieces are chained and the loop
  closed from the last point back to the first.

Every file is checked (:func:`~spn_torch.lane.world.track_checks.check_track`): a centreline
that crosses itself (unless ``crossings`` declares it), lanes that overlap, a lane narrower
than the robot or fewer than 3 points raise :class:`TrackError` naming the file and field.

The robot starts at arc length 0 heading along the centreline: the named tracks are rotated so
that arc length 0 lies on a straight-ish part away from corners and the crossing.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from spn_torch.lane.world.config import WorldConfig
from spn_torch.lane.world.procedural import KINDS
from spn_torch.lane.world.sampling import sample_track
from spn_torch.lane.world.shapes import figure_eight_track, mountain_track, random_track, square_track
from spn_torch.lane.world.track import Track
from spn_torch.lane.world.track_checks import TrackError
from spn_torch.lane.world.track_json import track_from_dict

PIECE_STEP = 0.02  # metres between centreline points built from pieces
PIECES_FIELDS = {"name", "lane_width", "band_width", "marking", "crossings", "start", "pieces"}
HELD_OUT_KEY = 0x5E1D  # seeds procedural simulator tracks apart from the training data's streams


def _start_at(track: Track, fraction: float) -> Track:
    """The same loop with arc length 0 moved ``fraction`` of the points along."""
    pts = np.roll(track.centerline, -int(round(fraction * len(track.centerline))), axis=0)
    return Track(pts, track.lane_width, track.band_width, name=track.name, marking=track.marking)


def track0() -> Track:
    """The paper's Track 0: a 2.4 m square with 90-degree corners; starts mid-side."""
    return _start_at(square_track(), 1 / 8)


def track1() -> Track:
    """The paper's Track 1: an infinity-shaped loop with a lane crossing; starts between lobes."""
    return _start_at(figure_eight_track(), 1 / 8)


def track2() -> Track:
    """The paper's Track 2: a mountain road of steep alternating curves, narrow (0.26 m) lane."""
    return mountain_track()


TRACKS: dict[str, Callable[[], Track]] = {"square": track0, "figure_eight": track1, "mountain": track2}
ALIASES = {
    "track0": "square", "0": "square",
    "track1": "figure_eight", "1": "figure_eight", "infinity": "figure_eight", "figure8": "figure_eight",
    "track2": "mountain", "2": "mountain",
}
PAPER_TRACKS = ("square", "figure_eight", "mountain")


def track_from_pieces(spec: Mapping[str, Any], source: str = "<pieces>") -> Track:
    """Build a closed, checked track from straight and arc pieces (see the module docstring);
    :class:`TrackError` names ``source`` and the field."""
    unknown = set(spec) - PIECES_FIELDS
    if unknown:
        raise TrackError(f"{source}: unknown field(s) {sorted(unknown)}; known: {sorted(PIECES_FIELDS)}")
    pieces = spec.get("pieces")
    if not isinstance(pieces, list) or not pieces:
        raise TrackError(f"{source}: field 'pieces' must be a non-empty list")
    start = spec.get("start", [0.0, 0.0, 0.0])
    if not (isinstance(start, list) and len(start) == 3):
        raise TrackError(f"{source}: field 'start' must be [x, y, heading_degrees], got {start!r}")
    x, y, h = float(start[0]), float(start[1]), math.radians(float(start[2]))
    pts = [(x, y)]
    for i, piece in enumerate(pieces):
        where = f"{source}: pieces[{i}]"
        if not isinstance(piece, dict):
            raise TrackError(f"{where} must be an object, got {piece!r}")
        if "straight" in piece:
            length = float(piece["straight"])
            if not length > 0:
                raise TrackError(f"{where}: 'straight' must be a positive length, got {length}")
            n = max(1, int(math.ceil(length / PIECE_STEP)))
            for k in range(1, n + 1):  # building a track is not a hot path
                pts.append((x + math.cos(h) * length * k / n, y + math.sin(h) * length * k / n))
            x, y = pts[-1]
        elif "arc" in piece:
            r, ang = float(piece["arc"]), math.radians(float(piece.get("angle", 90.0)))
            if not r > 0:
                raise TrackError(f"{where}: 'arc' radius must be positive, got {r}")
            n = max(2, int(math.ceil(abs(ang) * r / PIECE_STEP)))
            side = 1.0 if ang > 0 else -1.0
            cx, cy = x - side * r * math.sin(h), y + side * r * math.cos(h)
            for k in range(1, n + 1):
                hk = h + ang * k / n
                pts.append((cx + side * r * math.sin(hk), cy - side * r * math.cos(hk)))
            x, y = pts[-1]
            h += ang
        else:
            raise TrackError(f"{where}: expected a 'straight' or an 'arc' piece, got keys {sorted(piece)}")
    closed = np.array(pts[:-1] if np.allclose(pts[0], pts[-1], atol=1e-6) else pts)
    rest = {k: spec[k] for k in ("lane_width", "band_width", "marking", "crossings") if k in spec}
    return track_from_dict({"name": str(spec.get("name", Path(source).stem)), **rest, "centerline": closed}, source)


def random_track_named(prefix: str, seed: int) -> Track:
    """``random:SEED``: the smooth loop of :func:`random_track` (the old data generator's)."""
    tr = random_track(seed)
    tr.name = f"random_{seed}"
    return tr


def procedural_sim_track(kind: str, seed: int) -> Track:
    """``world:SEED`` (a track drawn from the default :class:`WorldConfig`) or ``KIND:SEED``
    (``smooth`` / ``blocks`` / ``polygon`` / ``wavy`` with the default world's lane, band and
    corner draws). The random stream is keyed by ``HELD_OUT_KEY``, so these are never the
    tracks ``make_dataset`` draws for training (it seeds with plain integers)."""
    world = WorldConfig() if kind == "world" else dataclasses.replace(WorldConfig(), track_kinds=((kind, 1.0),))
    tr = sample_track(np.random.default_rng([seed, HELD_OUT_KEY]), world)
    tr.name = f"{kind}_{seed}" if kind == "world" else f"{tr.name}_{seed}"
    return tr


def load_track(spec: str | Path | Mapping[str, Any] | Track) -> Track:
    """A :class:`Track` from a name, ``random:SEED``, ``world:SEED``, ``KIND:SEED``, a JSON
    file path or a dict."""
    if isinstance(spec, Track):
        return spec
    if isinstance(spec, Mapping):
        return track_from_pieces(spec) if "pieces" in spec else Track.from_dict(dict(spec))
    text = str(spec)
    key = ALIASES.get(text.lower(), text.lower())
    if key in TRACKS:
        return TRACKS[key]()
    prefix, _, seed_text = key.partition(":")
    if seed_text and prefix in ("random", "world", *KINDS):
        try:
            seed = int(seed_text)
        except ValueError:
            raise ValueError(f"track {text!r}: expected {prefix}:SEED with an integer seed") from None
        return random_track_named(prefix, seed) if prefix == "random" else procedural_sim_track(prefix, seed)
    path = Path(text)
    if path.suffix.lower() == ".json" or path.exists():
        try:
            obj = json.loads(path.read_text())
        except OSError as exc:
            raise TrackError(f"{path}: cannot read track file ({exc.strerror})") from None
        except json.JSONDecodeError as exc:
            raise TrackError(f"{path}: invalid JSON ({exc})") from None
        if isinstance(obj, dict) and "pieces" in obj:
            return track_from_pieces(obj, source=str(path))
        return Track.from_dict(obj, source=str(path))
    names = sorted(TRACKS) + sorted(ALIASES) + ["random:SEED", "world:SEED"] + [f"{k}:SEED" for k in KINDS] + [
        "path/to/track.json"]
    raise ValueError(f"unknown track {text!r}; expected one of {names}")


def sharpest_turn_s(track: Track, window: float = 0.3, step: float = 0.02) -> float:
    """Arc length (m) where the centreline turns most within ``window`` metres (the middle of
    that window): the hardest corner of a track, e.g. for short runs that must contain it."""
    s = np.arange(0.0, track.length, step)
    heading = track.pose_at(s)[:, 2]
    k = max(1, int(round(window / step)))
    turn = np.abs(np.angle(np.exp(1j * (np.roll(heading, -k) - heading))))
    return float((s[int(np.argmax(turn))] + window / 2) % track.length)
