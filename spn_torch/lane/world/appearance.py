"""Appearance: the per-frame look of a scene (colours, lighting, texture, noise, camera jitter)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np


@dataclass(frozen=True)
class Appearance:
    """Randomized per-frame settings (colours are BGR 0..255).

    Use :meth:`sample` for the training distribution and ``dataclasses.replace`` (or
    :meth:`shifted`) to fix or shift settings, e.g. ``app.shifted(light=0.3)`` for a dark
    scene or ``floor_bgr=(40, 40, 40)`` for a grey floor.
    """

    floor_bgr: tuple[float, float, float] = (60.0, 100.0, 112.0)
    band_bgr: tuple[float, float, float] = (225.0, 215.0, 200.0)
    background_bgr: tuple[float, float, float] = (70.0, 75.0, 78.0)
    light: float = 1.0  # global gain
    gradient: tuple[float, float] = (0.0, 0.0)  # relative gain change across x and y of the image
    vignette: float = 0.15
    texture: float = 0.08  # floor texture contrast
    glare_count: int = 2
    glare_strength: float = 50.0
    noise_sigma: float = 2.0
    blur_sigma: float = 0.5  # in output pixels
    pitch_offset: float = 0.0  # rad, added to Camera.pitch
    height_offset: float = 0.0  # m, added to Camera.height

    MAX_GLARE = 4

    @classmethod
    def sample(cls, rng: np.random.Generator) -> "Appearance":
        """Draw settings from the training distribution."""
        u = rng.uniform
        red = u(85, 150)  # brownish / olive floor: R >= G > B
        floor = (red * u(0.42, 0.75), red * u(0.78, 0.97), red)
        floor = tuple(float(v) for v in floor)
        grey = u(195, 240)  # white paper, slightly bluish like the real frames
        band = tuple(float(min(255.0, grey * k)) for k in (1.0 + u(0, 0.06), 1.0 + u(-0.03, 0.03), 1.0 - u(0, 0.08)))
        bg = tuple(float(v) for v in np.array([u(30, 110)] * 3) + rng.normal(0, 8, 3))
        return cls(
            floor_bgr=floor,
            band_bgr=band,
            background_bgr=bg,
            light=float(u(0.7, 1.25)),
            gradient=(float(rng.normal(0, 0.15)), float(rng.normal(0, 0.15))),
            vignette=float(u(0.0, 0.3)),
            texture=float(u(0.02, 0.08)),
            glare_count=int(rng.integers(0, cls.MAX_GLARE + 1)),
            glare_strength=float(u(20, 90)),
            noise_sigma=float(u(0.5, 5.0)),
            blur_sigma=float(u(0.2, 1.0)),
            pitch_offset=float(rng.normal(0, math.radians(1.5))),
            height_offset=float(rng.normal(0, 0.01)),
        )

    def shifted(self, **changes: Any) -> "Appearance":
        """A copy with some fields replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)


def stack_appearances(apps: Sequence[Appearance]) -> dict[str, np.ndarray]:
    """Per-field float32 arrays over frames: ``(n,)`` for scalars, ``(n, k)`` for tuples."""
    names = [f.name for f in dataclasses.fields(Appearance)]
    return {k: np.array([getattr(a, k) for a in apps], dtype=np.float32) for k in names}
