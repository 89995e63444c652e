"""Training-frame augmentation on raw BGR frames, before preprocessing, the same for every model.

:class:`AugmentConfig` (the ``augment`` config group) and :func:`augment_frames`, which returns
the original frames followed by ``copies`` randomly transformed copies of each:

* ``mirror``: each copy is flipped left-right with probability 1/2, and its label LEFT (1)
  and RIGHT (2) swapped (UP stays UP);
* ``shift``: a translation by whole pixels, ``dx, dy`` uniform in ``-shift .. shift``, the
  border replicated (``shift_y`` bounds ``dy`` separately; default the same as ``shift``);
* ``brightness`` / ``contrast``: ``x' = clip(a (x - 128) + 128 + b)`` with
  ``a`` uniform in ``1 +- contrast`` and ``b`` uniform in ``+- brightness * 255``.

Deterministic for the seed. The validation and test frames are never augmented.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Mapping, Optional, Tuple

import numpy as np

from spn_torch.field_checks import is_finite_number, is_int

LEFT, RIGHT = 1, 2


@dataclass(frozen=True)
class AugmentConfig:
    """How many transformed copies of each training frame, and which transforms (see module doc)."""

    copies: int = 0
    mirror: bool = True
    shift: int = 3
    shift_y: Optional[int] = None
    brightness: float = 0.0
    contrast: float = 0.0

    def __post_init__(self) -> None:
        _need(is_int(self.copies) and self.copies >= 0, "copies", self.copies, "an integer >= 0")
        _need(isinstance(self.mirror, bool), "mirror", self.mirror, "a bool")
        _need(is_int(self.shift) and 0 <= self.shift <= 20, "shift", self.shift, "an integer in 0..20")
        _need(self.shift_y is None or (is_int(self.shift_y) and 0 <= self.shift_y <= 20), "shift_y", self.shift_y,
              "null or an integer in 0..20")
        _need(is_finite_number(self.brightness) and 0 <= self.brightness <= 1, "brightness", self.brightness, "a number in [0, 1]")
        _need(is_finite_number(self.contrast) and 0 <= self.contrast < 1, "contrast", self.contrast, "a number in [0, 1)")

    @property
    def enabled(self) -> bool:
        return self.copies > 0

    def to_dict(self) -> dict:
        return asdict(self)


def augment_config(fields: Mapping[str, Any] | None) -> AugmentConfig:
    """An :class:`AugmentConfig` from a config group (``name`` ignored); unknown fields are errors."""
    items = {k: v for k, v in dict(fields or {}).items() if k != "name"}
    known = set(AugmentConfig.__dataclass_fields__)
    unknown = sorted(set(items) - known)
    if unknown:
        raise ValueError(f"augment: unknown field(s) {unknown}; AugmentConfig accepts {sorted(known)}")
    return AugmentConfig(**items)


def mirror_frames(frames: np.ndarray, labels: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Left-right flipped frames ``(n, H, W, 3)`` and labels with LEFT and RIGHT swapped."""
    flipped = np.ascontiguousarray(frames[:, :, ::-1])
    swapped = np.where(labels == LEFT, RIGHT, np.where(labels == RIGHT, LEFT, labels))
    return flipped, swapped.astype(labels.dtype)


def shift_frames(frames: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """Translate frame ``i`` by ``(dx[i], dy[i])`` pixels (content moves right/down for positive
    values), replicating the border. Groups the frames by shift (at most ``(2s + 1)^2`` groups)."""
    n, h, w = frames.shape[:3]
    out = np.empty_like(frames)
    s = int(max(np.abs(dx).max(initial=0), np.abs(dy).max(initial=0)))
    padded = np.pad(frames, ((0, 0), (s, s), (s, s), (0, 0)), mode="edge") if s else frames
    for sx, sy in set(zip(dx.tolist(), dy.tolist())):
        idx = np.flatnonzero((dx == sx) & (dy == sy))
        out[idx] = padded[idx, s - sy : s - sy + h, s - sx : s - sx + w]
    return out


def photometric(frames: np.ndarray, gain: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """``clip(gain (x - 128) + 128 + offset)`` per frame (``gain``, ``offset`` ``(n,)``), uint8."""
    x = frames.astype(np.float32)
    y = gain[:, None, None, None] * (x - 128.0) + 128.0 + offset[:, None, None, None]
    return np.clip(np.rint(y), 0, 255).astype(np.uint8)


def augment_frames(frames: np.ndarray, labels: np.ndarray, config: AugmentConfig, seed: int = 0) -> Tuple[np.ndarray, np.ndarray]:
    """The frames followed by ``config.copies`` transformed copies of each: ``((n * (1 + copies), H, W, 3), (n * (1 + copies),))``."""
    frames = np.asarray(frames)
    labels = np.asarray(labels, dtype=np.int64)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or len(frames) != len(labels):
        raise ValueError(f"augment_frames needs uint8 frames (n, H, W, 3) and labels (n,), got {frames.shape} {frames.dtype} and {labels.shape}")
    if not config.enabled or len(frames) == 0:
        return frames, labels
    rng = np.random.default_rng(seed)
    n = len(frames)
    xs, ys = [frames], [labels]
    sy_max = config.shift if config.shift_y is None else config.shift_y
    for _ in range(config.copies):
        x, y = frames, labels
        if config.mirror:
            flip = rng.random(n) < 0.5
            fx, fy = mirror_frames(frames[flip], labels[flip])
            x, y = x.copy(), y.copy()
            x[flip], y[flip] = fx, fy
        if config.shift or sy_max:
            dx = rng.integers(-config.shift, config.shift + 1, n)
            dy = rng.integers(-sy_max, sy_max + 1, n)
            x = shift_frames(x, dx, dy)
        if config.brightness or config.contrast:
            gain = rng.uniform(1 - config.contrast, 1 + config.contrast, n)
            offset = rng.uniform(-config.brightness, config.brightness, n) * 255.0
            x = photometric(x, gain, offset)
        xs.append(x)
        ys.append(y)
    return np.concatenate(xs), np.concatenate(ys)


def _need(ok: bool, field: str, value: Any, want: str) -> None:
    if not ok:
        raise ValueError(f"augment field {field!r} = {value!r} must be {want}")
