"""What the camera's sensor adds: optical blur, noise and 8-bit quantization."""

from __future__ import annotations

import numpy as np


def blur_batch(img: np.ndarray, sigma: np.ndarray, radius: int = 2) -> np.ndarray:
    """Separable Gaussian blur with a per-frame sigma: ``img`` (n, H, W, C), ``sigma`` (n,)."""
    offs = np.arange(-radius, radius + 1)
    w = np.exp(-(offs[None] ** 2) / (2 * np.maximum(sigma[:, None], 1e-3) ** 2))
    w /= w.sum(1, keepdims=True)  # (n, 2r+1)
    pad = np.pad(img, ((0, 0), (radius, radius), (radius, radius), (0, 0)), mode="edge")
    h, wd = img.shape[1:3]
    rows = sum(w[:, i, None, None, None] * pad[:, :, i : i + wd] for i in range(2 * radius + 1))
    return sum(w[:, i, None, None, None] * rows[:, i : i + h] for i in range(2 * radius + 1))


def expose(img: np.ndarray, A: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
    """Blur the float image ``(n, H, W, 3)`` per frame (``blur_sigma``), add Gaussian noise
    (``noise_sigma``) and quantize to uint8 ``(n, H, W, 3)``."""
    img = blur_batch(img, A["blur_sigma"])
    img = img + rng.normal(0.0, 1.0, img.shape) * A["noise_sigma"][:, None, None, None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
