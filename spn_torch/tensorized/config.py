"""Options of the convolutional tensorized SPN (:class:`ConvSPNConfig`) and its layer plan.

Every bad value is rejected here, before any data is read or any training starts, with a
:class:`ConvSPNConfigError` naming the field (``structure.<field>`` in a Hydra run).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, List, Sequence, Tuple

from spn_torch.field_checks import is_finite_number, is_int

PAIRINGS = ("aligned", "shuffled")
LEAF_INITS = ("data", "uniform")


class ConvSPNConfigError(ValueError):
    """A convolutional SPN option is invalid; the message names the field."""


@dataclass(frozen=True)
class StagePlan:
    """One merge stage: a patch product from ``(in_h, in_w)`` regions to ``(out_h, out_w)``,
    then ``out_channels`` sums per region over the ``in_channels`` products."""

    in_h: int
    in_w: int
    patch_h: int
    patch_w: int
    out_h: int
    out_w: int
    in_channels: int
    out_channels: int
    shared: bool


@dataclass(frozen=True)
class ConvSPNConfig:
    """A deep convolutional SPN over an image of discrete pixels (see docs/convspn.md).

    Attributes:
        components: ``K``, categorical leaves per pixel (>= 1).
        channels: sums per region after each merge stage except the last (whose sums are one
            per class); an int is used for every stage. Length ``len(patches) - 1``.
        patches: ``(patch_h, patch_w)`` of each merge stage, bottom up. A last region grid
            larger than 1x1 is closed by one product over all its regions.
        shared_stages: the lowest sum stages whose weights are shared across regions
            (convolutional); the stages above have per-region weights.
        padding: pad a grid that a patch does not tile with regions that stand for no pixel
            (still a valid SPN); False makes a non-tiling patch an error.
        pairing: ``aligned`` (product k multiplies channel k of each child) or ``shuffled``
            (a fixed random channel permutation per patch offset).
        leaf_init: ``data`` (per-pixel level frequencies, ``smoothing`` pseudo-counts, then noise)
            or ``uniform`` (noise only).
        init_noise: standard deviation of the Gaussian noise added to all initial logits.
        smoothing: pseudo-count of the data initialization (> 0).
    """

    components: int = 16
    channels: Any = 16
    patches: Any = ((2, 2), (2, 2), (2, 2), (2, 2))
    shared_stages: int = 2
    padding: bool = True
    pairing: str = "aligned"
    leaf_init: str = "data"
    init_noise: float = 0.5
    smoothing: float = 1.0

    def __post_init__(self) -> None:
        _need(is_int(self.components) and self.components >= 1, "components", self.components, "an integer >= 1")
        patches = self.patches
        _need(isinstance(patches, (list, tuple)) and len(patches) >= 1, "patches", patches,
              "a non-empty list of [patch_h, patch_w] pairs")
        fixed: List[Tuple[int, int]] = []
        for i, p in enumerate(patches):
            ok = isinstance(p, (list, tuple)) and len(p) == 2 and all(is_int(v) and v >= 1 for v in p)
            _need(ok, f"patches[{i}]", p, "a pair [patch_h, patch_w] of integers >= 1")
            fixed.append((int(p[0]), int(p[1])))
        object.__setattr__(self, "patches", tuple(fixed))
        n = len(fixed) - 1
        channels = self.channels
        if is_int(channels):
            channels = (int(channels),) * n
        _need(isinstance(channels, (list, tuple)) and len(channels) == n, "channels", self.channels,
              f"an integer or a list of {n} integers (one per merge stage below the class stage)")
        for i, c in enumerate(channels):
            _need(is_int(c) and c >= 1, f"channels[{i}]", c, "an integer >= 1")
        object.__setattr__(self, "channels", tuple(int(c) for c in channels))
        _need(is_int(self.shared_stages) and 0 <= self.shared_stages <= len(fixed), "shared_stages",
              self.shared_stages, f"an integer in 0..{len(fixed)}")
        _need(isinstance(self.padding, bool), "padding", self.padding, "a bool")
        _need(self.pairing in PAIRINGS, "pairing", self.pairing, f"one of {PAIRINGS}")
        _need(self.leaf_init in LEAF_INITS, "leaf_init", self.leaf_init, f"one of {LEAF_INITS}")
        _need(is_finite_number(self.init_noise) and self.init_noise >= 0, "init_noise", self.init_noise, "a number >= 0")
        _need(is_finite_number(self.smoothing) and self.smoothing > 0, "smoothing", self.smoothing, "a number > 0")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["patches"] = [list(p) for p in self.patches]
        d["channels"] = list(self.channels)
        return d


def plan_stages(config: ConvSPNConfig, height: int, width: int, num_classes: int) -> List[StagePlan]:
    """The merge stages of ``config`` on a ``height x width`` image, bottom up.

    Raises:
        ConvSPNConfigError: a patch larger than the region grid left at its depth (the image
            cannot take that depth), or a patch that does not tile its grid without ``padding``.
    """
    _need(is_int(height) and is_int(width) and height >= 1 and width >= 1, "image", (height, width), "a positive size")
    _need(is_int(num_classes) and num_classes >= 2, "num_classes", num_classes, "an integer >= 2")
    h, w = int(height), int(width)
    plans: List[StagePlan] = []
    in_ch = config.components
    outs = list(config.channels) + [int(num_classes)]
    for i, (ph, pw) in enumerate(config.patches):
        if ph > h or pw > w:
            raise ConvSPNConfigError(
                f"patches[{i}] = [{ph}, {pw}] is larger than the {h}x{w} region grid left at that depth: "
                f"a {height}x{width} image cannot take {len(config.patches)} merge stages of these sizes")
        if not config.padding and (h % ph or w % pw):
            raise ConvSPNConfigError(
                f"patches[{i}] = [{ph}, {pw}] does not tile the {h}x{w} region grid at that depth "
                f"(image {height}x{width}); choose patches that divide it or set padding: true")
        oh, ow = math.ceil(h / ph), math.ceil(w / pw)
        plans.append(StagePlan(h, w, ph, pw, oh, ow, in_ch, outs[i], i < config.shared_stages))
        h, w, in_ch = oh, ow, outs[i]
    return plans


def _need(ok: bool, field: str, value: Any, want: str) -> None:
    if not ok:
        raise ConvSPNConfigError(f"convspn field {field!r} = {value!r} must be {want}")


def config_from(values: Sequence[Tuple[str, Any]] | dict) -> ConvSPNConfig:
    """A :class:`ConvSPNConfig` from a mapping; unknown keys are errors naming them."""
    items = dict(values)
    known = set(ConvSPNConfig.__dataclass_fields__)
    unknown = sorted(set(items) - known)
    if unknown:
        raise ConvSPNConfigError(f"unknown convspn field(s) {unknown}; known: {sorted(known)}")
    return ConvSPNConfig(**items)
