"""Light on the scene: background past the floor, gain, gradient, vignette and glare.

All functions work on output-resolution pixels: normalized coordinates ``un``, ``vn``
``(P,)`` in ``[-0.5, 0.5]`` (right and down positive).
"""

from __future__ import annotations

import numpy as np

from spn_torch.lane.world.appearance import Appearance


def background(A: dict[str, np.ndarray], un: np.ndarray, vn: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """What lies beyond the floor (walls, furniture): BGR ``(n, P, 3)``, a horizontal ripple of
    random frequency and phase, darker towards the bottom."""
    n = len(A["light"])
    un, vn = un[None], vn[None]
    bg_var = 0.85 + 0.15 * np.sin(un * rng.uniform(5, 25, (n, 1)) + rng.uniform(0, 6.3, (n, 1)))
    return A["background_bgr"][:, None, :] * (bg_var * (1 - 0.5 * (vn + 0.5)))[..., None]


def shade(A: dict[str, np.ndarray], un: np.ndarray, vn: np.ndarray) -> np.ndarray:
    """Gain per pixel ``(n, P)``: ``light`` x linear ``gradient`` x radial vignette."""
    un, vn = un[None], vn[None]
    col = lambda key: A[key][:, None]  # noqa: E731
    gx, gy = A["gradient"][:, 0:1], A["gradient"][:, 1:2]
    return col("light") * (1 + gx * un + gy * vn) * (1 - col("vignette") * (un**2 + vn**2) * 2)


def glare(A: dict[str, np.ndarray], un: np.ndarray, vn: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Specular reflections of ceiling lights: vertically elongated bright blobs, ``(n, P)``."""
    n = len(A["light"])
    k = Appearance.MAX_GLARE
    cx = rng.uniform(-0.5, 0.5, (n, k, 1))
    cy = rng.uniform(-0.2, 0.4, (n, k, 1))
    sx = rng.uniform(0.02, 0.07, (n, k, 1))
    sy = sx * rng.uniform(2.0, 5.0, (n, k, 1))
    amp = rng.uniform(0.4, 1.0, (n, k, 1))
    active = np.arange(k)[None, :, None] < A["glare_count"][:, None, None]
    blobs = np.exp(-((un - cx) ** 2 / (2 * sx**2) + (vn - cy) ** 2 / (2 * sy**2)))
    return (blobs * amp * active).sum(1) * A["glare_strength"][:, None]


def shadows(A: dict[str, np.ndarray], un: np.ndarray, vn: np.ndarray) -> np.ndarray | None:
    """Gain ``(n, P)`` of up to ``MAX_SHADOW`` soft-edged half-plane shadows per frame (the
    robot's own, a person's, furniture): shadow ``k`` covers the pixels past the line at
    ``shadow_offset[k]`` in direction ``shadow_angle[k]`` and takes away ``shadow_strength``
    of the light, with an edge ``shadow_softness`` wide. None when no frame has a shadow."""
    if not np.any(A["shadow_count"] > 0):
        return None
    k = Appearance.MAX_SHADOW
    ang, off = A["shadow_angle"][:, :, None], A["shadow_offset"][:, :, None]  # (n, k, 1)
    side = un * np.cos(ang) + vn * np.sin(ang) - off  # (n, k, P)
    soft = np.maximum(A["shadow_softness"], 1e-3)[:, None, None]
    cover = 1.0 / (1.0 + np.exp(-np.clip(side / soft, -30, 30)))
    active = np.arange(k)[None, :, None] < A["shadow_count"][:, None, None]
    return np.prod(1.0 - A["shadow_strength"][:, None, None] * cover * active, axis=1).astype(np.float32)
