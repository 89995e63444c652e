"""What the camera's sensor adds: motion blur, optical blur, noise and 8-bit quantization."""

from __future__ import annotations

import cv2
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


def streak_kernel(length: float, angle: float, samples: int = 15) -> np.ndarray:
    """Normalized ``(k, k)`` float32 kernel of a straight streak ``length`` pixels long in image
    direction ``angle`` (rad, 0 = sideways), centred, drawn with bilinear weights."""
    half = int(np.ceil(length / 2)) + 1
    k = 2 * half + 1
    t = (np.arange(samples) / (samples - 1) - 0.5) * length
    x, y = half + t * np.cos(angle), half + t * np.sin(angle)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    kernel = np.zeros((k, k), np.float64)
    for dy, dx, w in ((0, 0, (1 - fx) * (1 - fy)), (0, 1, fx * (1 - fy)), (1, 0, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(kernel, (y0 + dy, x0 + dx), w)
    return (kernel / kernel.sum()).astype(np.float32)


def motion_blur(img: np.ndarray, length: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Each frame of ``img`` (n, H, W, C) smeared along a streak of ``length`` output pixels in
    image direction ``angle`` (rad), both ``(n,)``; edges repeat. One OpenCV filter per frame."""
    out = np.empty_like(img, dtype=np.float32)
    for i in range(len(img)):  # per frame, each a whole-image filter
        out[i] = cv2.filter2D(img[i].astype(np.float32), -1, streak_kernel(float(length[i]), float(angle[i])),
                              borderType=cv2.BORDER_REPLICATE)
    return out


def expose(img: np.ndarray, A: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
    """Streak (``motion_blur``) and blur the float image ``(n, H, W, 3)`` per frame
    (``blur_sigma``), add Gaussian noise (``noise_sigma``) and quantize to uint8 ``(n, H, W, 3)``."""
    moving = np.flatnonzero(A["motion_blur"] > 0.25)
    if len(moving):
        img = img.copy()
        img[moving] = motion_blur(img[moving], A["motion_blur"][moving], A["motion_angle"][moving])
    img = blur_batch(img, A["blur_sigma"])
    img = img + rng.normal(0.0, 1.0, img.shape) * A["noise_sigma"][:, None, None, None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
