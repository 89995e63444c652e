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
