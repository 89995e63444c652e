"""Draws from a :class:`WorldConfig`: tracks, per-frame appearances, poses with recovery poses."""

from __future__ import annotations

import colorsys
import math

import numpy as np

from spn_torch.lane.world.appearance import FLOOR_PATTERNS, Appearance
from spn_torch.lane.world.camera import Camera
from spn_torch.lane.world.config import WorldConfig, WorldConfigError
from spn_torch.lane.world.procedural import procedural_track
from spn_torch.lane.world.rollouts import rollout_poses
from spn_torch.lane.world.track import Track
from spn_torch.lane.world.track_checks import segment_crossings

DEFAULT_WORLD = WorldConfig()
ROLLOUT_POSES_PER_RUN = 30  # rollout poses drawn per rollout (more rollouts: more varied starts)


def _pick(weights: tuple[tuple[str, float], ...], rng: np.random.Generator) -> str:
    names = [k for k, _ in weights]
    w = np.array([v for _, v in weights], dtype=np.float64)
    return names[int(rng.choice(len(names), p=w / w.sum()))]


def _uniform(r: tuple[float, float], rng: np.random.Generator) -> float:
    return float(rng.uniform(r[0], r[1]))


def hsv_to_bgr(hue_deg: float, saturation: float, value: float) -> tuple[float, float, float]:
    """BGR (0-255) of a colour given by hue (degrees), saturation (0-1) and value (0-255)."""
    r, g, b = colorsys.hsv_to_rgb((hue_deg % 360.0) / 360.0, saturation, value / 255.0)
    return (255.0 * b, 255.0 * g, 255.0 * r)


def paper_bgr(value: float, blue_ratio: float) -> tuple[float, float, float]:
    """White paper of brightest channel ``value`` and blue / red ratio ``blue_ratio``; green halfway."""
    if blue_ratio >= 1.0:
        b, r = value, value / blue_ratio
    else:
        b, r = value * blue_ratio, value
    return (b, (b + r) / 2, r)


def sample_track(rng: np.random.Generator, world: WorldConfig | None = None, kind: str | None = None) -> Track:
    """One procedural track: kind (unless given), lane and band widths, marking and corners drawn from ``world``."""
    w = world or DEFAULT_WORLD
    kind = _pick(w.track_kinds, rng) if kind is None else kind
    lane = _uniform(w.lane_width_m, rng)
    centre = rng.random() < w.centre_line_prob
    if centre:
        band = _uniform(w.centre_line_m, rng)
    else:
        lo, hi = w.band_width_m
        band = float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    return procedural_track(kind, rng, lane, band, "centre_line" if centre else "edges", w.sharp_corner_prob,
                            w.corner_radius_m, crossing_angle=w.crossing_angle_deg)


def split_kinds(weights: tuple[tuple[str, float], ...], n: int, rng: np.random.Generator) -> list[str]:
    """``n`` kinds in proportion to ``weights`` by systematic sampling: one uniform offset ``u``,
    the points ``(u + i) / n`` (``i < n``) read off the weights' cumulative distribution, then
    shuffled. A kind of expected count ``n p`` is drawn ``floor(n p)`` or ``ceil(n p)`` times (an
    independent draw of 8 tracks at p = 0.4 gives 0-8, with 1 or fewer in 11 % of draws)."""
    if n <= 0:
        return []
    names = [k for k, _ in weights]
    w = np.array([v for _, v in weights], dtype=np.float64)
    cdf = np.cumsum(w / w.sum())
    points = (rng.random() + np.arange(n)) / n
    idx = np.minimum(np.searchsorted(cdf, points, side="right"), len(names) - 1)
    return [names[i] for i in rng.permutation(idx)]


def split_tracks(rng: np.random.Generator, n_tracks: int, world: WorldConfig | None = None) -> list[Track]:
    """The ``n_tracks`` procedural tracks of one split: the first ``world.crossing_tracks`` are
    crossing tracks, the others take kinds from ``world.track_kinds`` (independently, or by
    :func:`split_kinds` when ``world.stratified_kinds`` is 1). The same ``rng`` draws the tracks
    in order, so a data set and whoever re-draws its tracks (DAgger) get the same ones."""
    w = world or DEFAULT_WORLD
    if w.crossing_tracks > n_tracks:
        raise WorldConfigError(f"world.crossing_tracks: {w.crossing_tracks} crossing tracks asked for, but a split "
                               f"has only {n_tracks} tracks (data.tracks)")
    free = n_tracks - w.crossing_tracks
    drawn: list[str | None] = split_kinds(w.track_kinds, free, rng) if w.stratified_kinds else [None] * free
    return [sample_track(rng, w, kind) for kind in ["crossing"] * w.crossing_tracks + drawn]


def sample_appearance(rng: np.random.Generator, world: WorldConfig | None = None,
                      camera: Camera | None = None) -> Appearance:
    """One frame's appearance drawn from ``world``; camera height / pitch / field of view are
    drawn as absolute values and stored as offsets from ``camera`` (default ``Camera()``)."""
    w, cam = world or DEFAULT_WORLD, camera or Camera()
    u = lambda r: _uniform(r, rng)  # noqa: E731
    if rng.random() < w.other_floor_prob:
        hue, sat = rng.uniform(0.0, 360.0), rng.uniform(0.0, 0.5)
    else:
        hue, sat = u(w.floor_hue_deg), u(w.floor_saturation)
    floor = hsv_to_bgr(hue, sat, u(w.floor_value))
    if rng.random() < w.tape_prob:
        band = hsv_to_bgr(rng.uniform(0.0, 360.0), u(w.tape_saturation), u(w.tape_value))
    else:
        band = paper_bgr(u(w.paper_value), u(w.paper_blue))
    background = tuple(float(v) for v in np.clip(u(w.background_value) + rng.normal(0, 8, 3), 0, 255))
    pattern = FLOOR_PATTERNS.index(_pick(w.floor_patterns, rng))
    n_shadow = int(rng.integers(int(w.shadow_count[0]), int(w.shadow_count[1]) + 1))
    blur = u(w.motion_blur_px) if rng.random() < w.motion_blur_prob else 0.0
    return Appearance(
        floor_bgr=floor,
        band_bgr=band,
        background_bgr=background,
        light=u(w.light),
        gradient=(float(rng.normal(0, w.gradient)), float(rng.normal(0, w.gradient))),
        vignette=u(w.vignette),
        texture=u(w.floor_texture),
        glare_count=int(rng.integers(int(w.glare_count[0]), int(w.glare_count[1]) + 1)),
        glare_strength=u(w.glare_strength),
        noise_sigma=u(w.noise_sigma),
        blur_sigma=u(w.blur_sigma_px),
        pitch_offset=math.radians(u(w.camera_pitch_deg)) - cam.pitch,
        height_offset=u(w.camera_height_m) - cam.height,
        roll=math.radians(u(w.camera_roll_deg)),
        hfov_offset=math.radians(u(w.camera_hfov_deg)) - cam.hfov,
        floor_pattern=pattern,
        pattern_contrast=u(w.pattern_contrast) if pattern else 0.0,
        pattern_scale=u(w.pattern_scale_m),
        pattern_angle=float(rng.uniform(0, math.pi)),
        shadow_count=n_shadow,
        shadow_strength=u(w.shadow_strength),
        shadow_softness=u(w.shadow_softness),
        shadow_angle=(float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0, 2 * math.pi))),
        shadow_offset=(float(rng.uniform(-0.2, 0.5)), float(rng.uniform(-0.2, 0.5))),
        motion_blur=blur,
        motion_angle=float(rng.normal(0, 0.35)),
    )


def crossing_arc_lengths(track: Track) -> np.ndarray:
    """Arc lengths ``(2 k,)`` of the ``k`` places where the centreline crosses itself, on both
    branches (empty for a track without crossings)."""
    pairs = segment_crossings(track.centerline)
    seg = np.diff(np.r_[track.centerline, track.centerline[:1]], axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    return cum[pairs.reshape(-1)]


def corner_arc_lengths(track: Track, window: float = 0.3, min_turn_deg: float = 45.0, step: float = 0.02) -> np.ndarray:
    """Arc lengths ``(m,)`` (a grid of ``step`` m) at the middle of every ``window``-metre stretch
    of centreline whose heading turns by at least ``min_turn_deg``: the sharp turns a robot of
    0.30 m turning radius cannot follow without turning early (empty for a gently curved track)."""
    s = np.arange(0.0, track.length, step)
    heading = track.pose_at(s)[:, 2]
    k = max(1, int(round(window / step)))
    turn = np.abs(np.angle(np.exp(1j * (np.roll(heading, -k) - heading))))
    return (s[turn >= math.radians(min_turn_deg)] + window / 2) % track.length


def _focus_near(s: np.ndarray, anchors: np.ndarray, share: float, half_width: float, length: float,
                rng: np.random.Generator) -> np.ndarray:
    """Arc lengths ``s`` ``(n,)`` with a share ``share`` moved to within ``half_width`` m of a random
    one of ``anchors`` ``(m,)`` (crossings, sharp turns), modulo the track ``length``; ``s`` as it
    is (and no draw) when there is no anchor."""
    if not len(anchors):
        return s
    n = len(s)
    near = rng.random(n) < share
    at = anchors[rng.integers(0, len(anchors), n)] + rng.uniform(-1, 1, n) * half_width
    return np.where(near, at % length, s)


def world_poses(track: Track, n: int, rng: np.random.Generator, world: WorldConfig | None = None,
                return_s: bool = False) -> tuple[np.ndarray, ...]:
    """Poses ``(n, 3)`` and a recovery mask ``(n,)`` bool (``return_s=True``: and the arc length
    ``(n,)`` each pose was drawn at or tracked to, for labelling on the pose's own branch where
    the track crosses itself: ``expert_actions(..., s_near=s)``).

    Normal poses: uniform arc length, lateral offset uniform within ``lateral_frac`` of the
    half lane, Gaussian heading offset (``heading_std_deg``). Recovery poses (share
    ``recovery_prob``): lateral offset ``recovery_offset_frac`` x (half lane + band) to either
    side, heading offset uniform within +-``recovery_heading_deg``. Either kind drives the
    track the other way round with probability ``reverse_prob``. Rollout poses (share
    ``rollout_prob``) replace either kind: states of perturbed expert rollouts
    (:func:`~.rollouts.rollout_poses`) started from the first normal poses, one rollout per
    :data:`ROLLOUT_POSES_PER_RUN` rollout poses. On a track that crosses itself a share
    ``crossing_focus`` of the arc lengths is drawn within ``crossing_focus_m`` of a crossing
    (either branch), where the camera sees the other branch's markings cut across the lane. On
    a track with sharp turns (:func:`corner_arc_lengths`) a share ``corner_focus`` of them is
    drawn within ``corner_focus_m`` of one, where a robot that turns late leaves the lane.
    """
    w = world or DEFAULT_WORLD
    s = rng.uniform(0, track.length, n)
    if w.crossing_focus > 0:  # drawn only on crossing tracks, so the draws elsewhere stay as they were
        s = _focus_near(s, crossing_arc_lengths(track), w.crossing_focus, w.crossing_focus_m, track.length, rng)
    if w.corner_focus > 0:  # drawn only on tracks with sharp turns, so the draws elsewhere stay as they were
        s = _focus_near(s, corner_arc_lengths(track), w.corner_focus, w.corner_focus_m, track.length, rng)
    recovery = rng.random(n) < w.recovery_prob
    normal_d = rng.uniform(-1, 1, n) * w.lateral_frac * track.lane_width / 2
    normal_h = rng.normal(0, math.radians(w.heading_std_deg), n)
    reach = track.lane_width / 2 + (track.band_width if track.marking == "edges" else 0.0)
    lo, hi = w.recovery_offset_frac
    rec_d = rng.uniform(lo, hi, n) * reach * np.where(rng.random(n) < 0.5, -1.0, 1.0)
    rec_h = rng.uniform(-1, 1, n) * math.radians(w.recovery_heading_deg)
    d = np.where(recovery, rec_d, normal_d)
    h = np.where(recovery, rec_h, normal_h) + np.where(rng.random(n) < w.reverse_prob, np.pi, 0.0)
    poses = track.pose_at(s, d, h)
    if w.rollout_prob > 0:  # drawn only when on, so rollout_prob=0 keeps the earlier draws bit for bit
        rolled = rng.random(n) < w.rollout_prob
        m = int(rolled.sum())
        if m:
            r = max(1, math.ceil(m / ROLLOUT_POSES_PER_RUN))
            starts, start_s = poses[~recovery][:r], s[~recovery][:r]
            if not len(starts):
                starts, start_s = poses[:1], s[:1]
            poses[rolled], s[rolled] = rollout_poses(track, m, rng, starts, w.rollout_length_m, w.rollout_perturb_prob,
                                                     w.rollout_perturb_s, w.expert_lookahead_m, start_s=start_s,
                                                     return_s=True)
            recovery = recovery & ~rolled
    return (poses, recovery, s) if return_s else (poses, recovery)
