"""Appearance: the per-frame look of a scene (colours, lighting, texture, noise, camera jitter).

Every field's default is neutral where it adds an effect (no roll, no pattern, no shadow, no
motion blur), so ``Appearance()`` is the plain scene; :meth:`Appearance.sample` draws the
training distribution of a :class:`~spn_torch.lane.world.config.WorldConfig`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

if TYPE_CHECKING:
    from spn_torch.lane.world.camera import Camera
    from spn_torch.lane.world.config import WorldConfig

FLOOR_PATTERNS = ("plain", "planks", "tiles")


@dataclass(frozen=True)
class Appearance:
    """Randomized per-frame settings (colours are BGR 0..255, angles radians).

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
    roll: float = 0.0  # rad, camera rotation about its axis (positive: the scene turns counterclockwise in the image)
    hfov_offset: float = 0.0  # rad, added to Camera.hfov
    floor_pattern: int = 0  # index into FLOOR_PATTERNS
    pattern_contrast: float = 0.0
    pattern_scale: float = 0.3  # m, plank width / tile size
    pattern_angle: float = 0.0  # rad, direction of the planks / tile grid on the floor
    shadow_count: int = 0
    shadow_strength: float = 0.0  # fraction of light a shadow takes away
    shadow_softness: float = 0.05  # edge width, fraction of the image width
    shadow_angle: tuple[float, float] = (0.0, 0.0)  # rad, direction each shadow extends to (image plane)
    shadow_offset: tuple[float, float] = (0.0, 0.0)  # where each shadow's edge lies (normalized image units)
    motion_blur: float = 0.0  # streak length, output pixels
    motion_angle: float = 0.0  # rad, streak direction in the image (0: sideways)

    MAX_GLARE = 4
    MAX_SHADOW = 2

    @classmethod
    def sample(cls, rng: np.random.Generator, world: "WorldConfig | None" = None,
               camera: "Camera | None" = None) -> "Appearance":
        """Draw settings from the training distribution of ``world`` (default
        :class:`~spn_torch.lane.world.config.WorldConfig`) for ``camera`` (default ``Camera()``)."""
        from spn_torch.lane.world.sampling import sample_appearance

        return sample_appearance(rng, world, camera)

    def shifted(self, **changes: Any) -> "Appearance":
        """A copy with some fields replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)


def stack_appearances(apps: Sequence[Appearance]) -> dict[str, np.ndarray]:
    """Per-field float32 arrays over frames: ``(n,)`` for scalars, ``(n, k)`` for tuples."""
    names = [f.name for f in dataclasses.fields(Appearance)]
    return {k: np.array([getattr(a, k) for a in apps], dtype=np.float32) for k in names}
