"""The robot's camera: pinhole parameters and where each pixel's viewing ray meets the floor.

The camera sits ``height`` above the floor at the robot's pose, looks along the heading and is
tilted ``pitch`` down. Rays are computed once per camera on a supersampled pixel grid; per
frame they are intersected with the floor for that frame's pitch and height and moved by the
pose into world coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spn_torch.lane.world.constants import IMAGE_HEIGHT, IMAGE_WIDTH

SUPERSAMPLE = 2  # rays per output pixel along each axis (anti-aliasing)


@dataclass(frozen=True)
class Camera:
    """Pinhole camera on the robot: ``height`` (m), downward ``pitch`` (rad), horizontal
    field of view ``hfov`` (rad), image ``width`` x ``height_px``, ``max_range`` (m) past
    which the floor fades into the background."""

    height: float = 0.17
    pitch: float = math.radians(17.0)
    hfov: float = math.radians(62.0)
    width: int = IMAGE_WIDTH
    height_px: int = IMAGE_HEIGHT
    max_range: float = 4.0


@dataclass
class FloorHits:
    """Where the rays of ``n`` frames meet the floor, each ``(n, P)`` over supersampled pixels:
    world ``wx``, ``wy`` (m), distance ahead of the camera ``fwd`` (m) and ``ground`` (the ray
    hits the floor within range)."""

    wx: np.ndarray
    wy: np.ndarray
    fwd: np.ndarray
    ground: np.ndarray


class CameraRays:
    """Pixel rays of ``camera`` on the ``SUPERSAMPLE``-times finer grid, plus the normalized
    coordinates of the output pixels (used by the image-space effects)."""

    def __init__(self, camera: Camera) -> None:
        self.camera = camera
        w, h = camera.width * SUPERSAMPLE, camera.height_px * SUPERSAMPLE
        f = (w / 2) / math.tan(camera.hfov / 2)
        u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
        self.right = ((u - w / 2) / f).ravel().astype(np.float32)  # (P,) ray slope to the right
        self.down = ((v - h / 2) / f).ravel().astype(np.float32)  # (P,) ray slope downward
        self.ss_shape = (h, w)
        uo, vo = np.meshgrid((np.arange(camera.width) + 0.5) / camera.width,
                             (np.arange(camera.height_px) + 0.5) / camera.height_px)
        self.un = (uo - 0.5).ravel().astype(np.float32)  # (P_out,) in [-0.5, 0.5], right positive
        self.vn = (vo - 0.5).ravel().astype(np.float32)  # (P_out,) in [-0.5, 0.5], down positive

    def cast(self, poses: np.ndarray, pitch: np.ndarray, height: np.ndarray, roll: np.ndarray | None = None,
             fov_scale: np.ndarray | None = None) -> FloorHits:
        """Floor points of every ray for poses ``(n, 3)``, camera ``pitch`` and ``height``
        ``(n, 1)``; optional per-frame ``roll`` (rad) and ``fov_scale`` ``(n, 1)``
        (``tan(hfov / 2)`` over the camera's own; 1 keeps its field of view)."""
        assert poses.ndim == 2 and poses.shape[1] == 3, poses.shape
        right, b = self.right[None], self.down[None]
        if fov_scale is not None and np.any(fov_scale != 1):
            right, b = right * fov_scale, b * fov_scale
        if roll is not None and np.any(roll != 0):
            c, s = np.cos(roll), np.sin(roll)
            right, b = right * c - b * s, right * s + b * c
        denom = np.sin(pitch) + b * np.cos(pitch)  # (n, P), > 0 when the ray hits the floor
        ground = denom > 1e-4
        t = height / np.where(ground, denom, 1.0)
        fwd = t * (np.cos(pitch) - b * np.sin(pitch))
        left = -t * right
        ground &= fwd < self.camera.max_range * 1.5
        c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
        wx = poses[:, 0:1] + fwd * c - left * s
        wy = poses[:, 1:2] + fwd * s + left * c
        return FloorHits(wx, wy, fwd, ground)

    def downsample(self, x: np.ndarray) -> np.ndarray:
        """Average 2x2 blocks: ``(n, P_supersampled, C)`` -> ``(n, P_out, C)``."""
        n, c = x.shape[0], x.shape[-1]
        hs, ws = self.ss_shape
        x = x.reshape(n, hs // 2, 2, ws // 2, 2, c)
        x = (x[:, :, 0, :, 0] + x[:, :, 0, :, 1] + x[:, :, 1, :, 0] + x[:, :, 1, :, 1]) * 0.25
        return x.reshape(n, -1, c)
