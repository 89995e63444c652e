"""World parameters: the distribution synthetic training frames are drawn from.

Every field has an allowed range; a value outside it raises :class:`WorldConfigError` naming
the field (``data.world.camera_pitch_deg: ...``). Three shapes of field:

* a **range** ``[lo, hi]`` (or one number for a fixed value): drawn uniformly per track or
  per frame (``band_width_m`` log-uniformly); both ends must lie in the allowed bounds;
* a **number** (a probability, a standard deviation, a limit);
* **weights** ``{name: weight}``: relative frequencies of the named choices (missing names
  weigh 0; at least one weight > 0).

The defaults cover the real robot's frames (white paper strips, some bluish, with sharp
corners on a shiny brown / olive floor, a wide field of view) and reach past them, so a policy
sees more than one world. ``docs/data.md`` lists the fields (:func:`fields_markdown` writes
that table).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

from spn_torch.lane.world.constants import ROBOT_WIDTH


class WorldConfigError(ValueError):
    """A world parameter that is unknown, malformed or outside its allowed range."""


@dataclass(frozen=True)
class Spec:
    """How a field is checked and documented: ``shape`` (range / number / weights), allowed
    ``bounds`` (numbers) or ``choices`` (weights), ``per`` (track / frame), ``meaning``."""

    shape: str
    meaning: str
    per: str
    bounds: tuple[float, float] = (0.0, 1.0)
    choices: tuple[str, ...] = ()
    integer: bool = False


def _range(default: tuple[float, float], bounds: tuple[float, float], per: str, meaning: str,
           integer: bool = False) -> Any:
    return dataclasses.field(default=default, metadata={"spec": Spec("range", meaning, per, bounds, integer=integer)})


def _number(default: float, bounds: tuple[float, float], per: str, meaning: str, integer: bool = False) -> Any:
    return dataclasses.field(default=default, metadata={"spec": Spec("number", meaning, per, bounds, integer=integer)})


def _weights(default: tuple[tuple[str, float], ...], per: str, meaning: str) -> Any:
    choices = tuple(k for k, _ in default)
    return dataclasses.field(default=default, metadata={"spec": Spec("weights", meaning, per, (0.0, 100.0), choices)})


@dataclass(frozen=True)
class WorldConfig:
    """The world distribution (see the module docstring; ``docs/data.md`` has the table)."""

    # ----- tracks -------------------------------------------------------------------
    track_kinds: tuple[tuple[str, float], ...] = _weights(
        (("smooth", 1.0), ("blocks", 2.0), ("polygon", 1.0), ("wavy", 1.0), ("crossing", 0.0)), "track",
        "shapes of the procedural tracks: smooth loops, blocks (90-degree corners both ways, hairpins, "
        "notches, steps), polygons (sharp corners of 20-95 degrees), wavy (S-bends), crossing (a figure eight: "
        "the lane crosses itself once)")
    lane_width_m: tuple[float, float] = _range(
        (0.25, 0.42), (ROBOT_WIDTH, 1.5), "track", "free lane between the markings (m); at least the robot's width")
    band_width_m: tuple[float, float] = _range(
        (0.08, 0.16), (0.01, 0.4), "track", "width of each edge band (m), log-uniform: narrow tape to wide paper strips")
    centre_line_prob: float = _number(
        0.0, (0.0, 1.0), "track", "share of tracks marked by one centre line instead of two edge bands")
    centre_line_m: tuple[float, float] = _range(
        (0.02, 0.06), (0.005, 0.2), "track", "width of the centre line (m)")
    sharp_corner_prob: float = _number(
        0.5, (0.0, 1.0), "track", "share of blocks / polygon corners left sharp (the rest rounded)")
    corner_radius_m: tuple[float, float] = _range(
        (0.3, 0.6), (0.05, 3.0), "track", "radius of the rounded corners (m; shrunk where edges are short)")
    crossing_angle_deg: tuple[float, float] = _range(
        (60.0, 120.0), (30.0, 150.0), "track", "angle between the two driving directions where a crossing track crosses itself (degrees; "
        "90: right angles, as the paper's figure eight)")
    crossing_tracks: int = _number(
        0, (0, 100), "split", "how many of each split's procedural tracks are crossing tracks (figure eights), "
        "whatever track_kinds says; the rest are drawn from track_kinds (at most data.tracks)", integer=True)
    corner_focus: float = _number(
        0.0, (0.0, 1.0), "track", "share of normal poses (and so of rollout starts) drawn near a sharp turn (the centreline "
        "turns at least 45 degrees within 0.3 m: blocks / polygon corners, hairpins); tracks without one are unaffected")
    corner_focus_m: float = _number(
        0.5, (0.0, 3.0), "track", "how far before or after a sharp turn (arc length, m) corner_focus poses are drawn")
    stratified_kinds: int = _number(
        0, (0, 1), "split", "1: the kinds of a split's tracks drawn from track_kinds follow its weights as closely as "
        "whole numbers allow (systematic sampling: each kind's count is within one of its expected count); "
        "0: each track's kind is drawn independently", integer=True)
    # ----- markings -----------------------------------------------------------------
    tape_prob: float = _number(
        0.0, (0.0, 1.0), "frame", "share of frames whose markings are coloured tape instead of white paper")
    paper_value: tuple[float, float] = _range(
        (170.0, 250.0), (0.0, 255.0), "frame", "brightness of white paper (brightest channel, 0-255)")
    paper_blue: tuple[float, float] = _range(
        (0.95, 1.3), (0.5, 2.0), "frame", "blue / red ratio of the paper (the real strips are bluish: 1.1-1.25)")
    tape_saturation: tuple[float, float] = _range(
        (0.35, 0.95), (0.0, 1.0), "frame", "saturation of coloured tape (any hue)")
    tape_value: tuple[float, float] = _range(
        (50.0, 240.0), (0.0, 255.0), "frame", "brightness of coloured tape (0-255)")
    # ----- floor --------------------------------------------------------------------
    floor_hue_deg: tuple[float, float] = _range(
        (25.0, 58.0), (0.0, 360.0), "frame", "hue of the floor (degrees; 20 orange-brown .. 60 olive; real: 32-52)")
    floor_saturation: tuple[float, float] = _range(
        (0.15, 0.55), (0.0, 1.0), "frame", "saturation of the floor (real: 0.2-0.4)")
    floor_value: tuple[float, float] = _range(
        (85.0, 160.0), (0.0, 255.0), "frame", "brightness of the floor (brightest channel; real: 90-130)")
    other_floor_prob: float = _number(
        0.0, (0.0, 1.0), "frame", "share of floors of any hue with saturation 0-0.5 (grey, blue, green, red ...)")
    floor_patterns: tuple[tuple[str, float], ...] = _weights(
        (("plain", 1.0), ("planks", 0.0), ("tiles", 0.0)), "frame",
        "floor pattern: plain (smooth stains only), wooden planks, tiles with grout lines")
    floor_texture: tuple[float, float] = _range(
        (0.02, 0.08), (0.0, 0.5), "frame", "contrast of the smooth floor stains")
    pattern_contrast: tuple[float, float] = _range(
        (0.03, 0.15), (0.0, 0.6), "frame", "contrast of planks / tiles")
    pattern_scale_m: tuple[float, float] = _range(
        (0.08, 0.5), (0.02, 2.0), "frame", "plank width / tile size (m)")
    glare_count: tuple[float, float] = _range(
        (0, 4), (0, 4), "frame", "reflections of ceiling lights on the shiny floor (whole number)", integer=True)
    glare_strength: tuple[float, float] = _range(
        (20.0, 100.0), (0.0, 255.0), "frame", "peak brightness added by a reflection (0-255)")
    # ----- light --------------------------------------------------------------------
    light: tuple[float, float] = _range(
        (0.7, 1.25), (0.05, 3.0), "frame", "overall gain of the light")
    gradient: float = _number(
        0.15, (0.0, 1.0), "frame", "standard deviation of the gain change across the image (x and y)")
    vignette: tuple[float, float] = _range(
        (0.0, 0.3), (0.0, 0.5), "frame", "darkening towards the image corners")
    shadow_count: tuple[float, float] = _range(
        (0, 0), (0, 2), "frame", "soft-edged shadows across the floor (whole number)", integer=True)
    shadow_strength: tuple[float, float] = _range(
        (0.15, 0.5), (0.0, 0.95), "frame", "how much a shadow darkens the floor (fraction)")
    shadow_softness: tuple[float, float] = _range(
        (0.01, 0.15), (0.001, 1.0), "frame", "width of a shadow's edge (fraction of the image width)")
    background_value: tuple[float, float] = _range(
        (30.0, 110.0), (0.0, 255.0), "frame", "brightness of what lies beyond the floor (0-255)")
    # ----- camera -------------------------------------------------------------------
    camera_height_m: tuple[float, float] = _range(
        (0.16, 0.18), (0.03, 0.6), "frame", "height of the camera above the floor (m)")
    camera_pitch_deg: tuple[float, float] = _range(
        (15.0, 19.0), (0.0, 60.0), "frame", "downward tilt of the camera (degrees)")
    camera_roll_deg: tuple[float, float] = _range(
        (-1.0, 1.0), (-30.0, 30.0), "frame", "rotation of the camera about its axis (degrees)")
    camera_hfov_deg: tuple[float, float] = _range(
        (58.0, 66.0), (30.0, 150.0), "frame", "horizontal field of view (degrees; the robot's webcam is wide)")
    # ----- sensor -------------------------------------------------------------------
    blur_sigma_px: tuple[float, float] = _range(
        (0.2, 1.1), (0.0, 3.0), "frame", "optical blur (Gaussian sigma, output pixels)")
    motion_blur_prob: float = _number(
        0.1, (0.0, 1.0), "frame", "share of frames with motion blur")
    motion_blur_px: tuple[float, float] = _range(
        (0.5, 4.0), (0.0, 12.0), "frame", "length of the motion-blur streak (output pixels), mostly sideways")
    noise_sigma: tuple[float, float] = _range(
        (0.5, 6.0), (0.0, 50.0), "frame", "sensor noise (standard deviation, 0-255 scale)")
    # ----- poses --------------------------------------------------------------------
    lateral_frac: float = _number(
        0.6, (0.0, 1.0), "frame", "normal poses: lateral offset up to this fraction of the half lane")
    heading_std_deg: float = _number(
        14.3, (0.0, 90.0), "frame", "normal poses: standard deviation of the heading offset (degrees)")
    reverse_prob: float = _number(
        0.5, (0.0, 1.0), "frame", "share of poses driving the track the other way round")
    recovery_prob: float = _number(
        0.2, (0.0, 1.0), "frame", "share of recovery poses (off centre, turned away), labelled by the expert")
    recovery_offset_frac: tuple[float, float] = _range(
        (0.5, 1.0), (0.0, 1.0), "frame", "recovery poses: lateral offset as a fraction of half lane + band")
    recovery_heading_deg: float = _number(
        45.0, (0.0, 90.0), "frame", "recovery poses: heading offset drawn uniformly up to this (degrees)")
    crossing_focus: float = _number(
        0.0, (0.0, 1.0), "frame", "on tracks that cross themselves: share of the normal poses (and so of the "
        "rollout starts) drawn within crossing_focus_m of a crossing, on either branch")
    crossing_focus_m: float = _number(
        1.0, (0.1, 3.0), "frame", "how far along the lane before or after a crossing those poses lie (m)")
    rollout_prob: float = _number(
        0.5, (0.0, 1.0), "frame", "share of poses taken from perturbed expert rollouts at the decision rate "
        "(through corners, overshoots and recoveries; spn_torch/lane/world/rollouts.py)")
    rollout_length_m: float = _number(
        2.0, (0.1, 20.0), "track", "rollouts: metres each rollout drives from a normal pose")
    rollout_perturb_prob: float = _number(
        0.1, (0.0, 1.0), "frame", "rollouts: chance per decision that a perturbation (a random action) starts")
    rollout_perturb_s: tuple[float, float] = _range(
        (0.2, 1.0), (0.0, 5.0), "frame", "rollouts: how long a perturbation holds its random action (s)")
    # ----- labels -------------------------------------------------------------------
    expert_lookahead_m: float = _number(
        0.35, (0.1, 1.0), "frame", "the labelling expert's lookahead (m): it steers at the centreline point this "
        "far ahead (0.25 drove sharp corners late at 300 ms latency)")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _check(f.name, getattr(self, f.name), f.metadata["spec"], "world"))

    # ----- construction ---------------------------------------------------------------

    @classmethod
    def from_mapping(cls, obj: Mapping[str, Any] | None, where: str = "world") -> "WorldConfig":
        """A config from a (Hydra / YAML) mapping; missing fields keep their defaults and every
        error names ``where.field``."""
        if obj is None:
            return cls()
        if isinstance(obj, WorldConfig):
            return obj
        if not isinstance(obj, Mapping):
            raise WorldConfigError(f"{where}: expected a mapping of world parameters, got {type(obj).__name__}")
        known = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(map(str, obj)) - set(known))
        if unknown:
            raise WorldConfigError(f"{where}: unknown field(s) {unknown}; known: {sorted(known)}")
        values = {k: _check(k, obj[k], known[k].metadata["spec"], where) for k in obj}
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """Plain values (ranges as lists, weights as dicts), the form :meth:`from_mapping` reads."""
        out = {}
        for f in dataclasses.fields(self):
            v, spec = getattr(self, f.name), f.metadata["spec"]
            out[f.name] = dict(v) if spec.shape == "weights" else list(v) if spec.shape == "range" else v
        return out


def _number_value(v: Any, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise WorldConfigError(f"{name}: expected a number, got {v!r}")
    return float(v)


def _check(key: str, value: Any, spec: Spec, where: str) -> Any:
    """The field's value in canonical form, or :class:`WorldConfigError` naming ``where.key``."""
    name = f"{where}.{key}"
    lo, hi = spec.bounds
    if spec.shape == "weights":
        items = value.items() if isinstance(value, Mapping) else value
        try:
            weights = {str(k): _number_value(w, f"{name}.{k}") for k, w in items}
        except (TypeError, ValueError) as exc:
            if isinstance(exc, WorldConfigError):
                raise
            raise WorldConfigError(f"{name}: expected {{choice: weight}}, got {value!r}") from None
        bad = sorted(set(weights) - set(spec.choices))
        if bad:
            raise WorldConfigError(f"{name}: unknown choice(s) {bad}; expected some of {list(spec.choices)}")
        for k, w in weights.items():
            if not lo <= w <= hi:
                raise WorldConfigError(f"{name}.{k}: weight {w:g} is outside the allowed range {lo:g}..{hi:g}")
        if not any(w > 0 for w in weights.values()):
            raise WorldConfigError(f"{name}: at least one weight must be > 0, got {weights}")
        return tuple((k, weights.get(k, 0.0)) for k in spec.choices)
    if spec.shape == "number":
        v = _number_value(value, name)
        if spec.integer and not v.is_integer():
            raise WorldConfigError(f"{name}: expected a whole number, got {value!r}")
        if not lo <= v <= hi:
            raise WorldConfigError(f"{name}: {v:g} is outside the allowed range {lo:g}..{hi:g}")
        return int(v) if spec.integer else v
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = (value, value)
    try:
        pair = tuple(value)
    except TypeError:
        raise WorldConfigError(f"{name}: expected [low, high] or a number, got {value!r}") from None
    if len(pair) != 2:
        raise WorldConfigError(f"{name}: expected [low, high] or a number, got {value!r}")
    a, b = (_number_value(v, name) for v in pair)
    if spec.integer and not (a.is_integer() and b.is_integer()):
        raise WorldConfigError(f"{name}: expected whole numbers, got {list(pair)}")
    if a > b:
        raise WorldConfigError(f"{name}: low {a:g} is above high {b:g}")
    for v in (a, b):
        if not lo <= v <= hi:
            raise WorldConfigError(f"{name}: {v:g} is outside the allowed range {lo:g}..{hi:g}")
    return (int(a), int(b)) if spec.integer else (a, b)


def _fmt_default(v: Any, spec: Spec) -> str:
    if spec.shape == "weights":
        return "{" + ", ".join(f"{k}: {w:g}" for k, w in v) + "}"
    if spec.shape == "range":
        return f"[{v[0]:g}, {v[1]:g}]"
    return f"{v:g}"


def fields_markdown() -> str:
    """The table of world parameters for ``docs/data.md``: field, meaning, allowed range, default."""
    lines = ["| field | per | meaning | allowed | default |", "|---|---|---|---|---|"]
    for f in dataclasses.fields(WorldConfig):
        spec = f.metadata["spec"]
        if spec.shape == "weights":
            allowed = "weights 0-100 for " + ", ".join(spec.choices)
        else:
            allowed = f"{spec.bounds[0]:g} .. {spec.bounds[1]:g}" + (" (whole numbers)" if spec.integer else "")
        lines.append(f"| `{f.name}` | {spec.per} | {spec.meaning} | {allowed} | `{_fmt_default(f.default, spec)}` |")
    return "\n".join(lines) + "\n"
