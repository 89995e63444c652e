"""Renderer: camera frames of a track, vectorized over frames and pixels.

Each frame: the camera's rays meet the floor (:mod:`camera`), the floor points are looked up in
the track's distance raster (:mod:`floor_map`) and coloured (:mod:`surface`), averaged down to
output pixels, lit (:mod:`lighting`) and exposed (:mod:`sensor`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

import numpy as np

from spn_torch.lane.world import lighting
from spn_torch.lane.world.appearance import Appearance, stack_appearances
from spn_torch.lane.world.camera import Camera, CameraRays
from spn_torch.lane.world.floor_map import FloorMap
from spn_torch.lane.world.sensor import expose
from spn_torch.lane.world.surface import surface_colour
from spn_torch.lane.world.track import Track


class Renderer:
    """Renders camera frames of ``track`` seen by ``camera``.

    Construction rasterizes the distance to the centreline on a 5 mm grid (plus a floor
    texture), once per track (:meth:`FloorMap.of`); each frame is then a handful of vectorized numpy operations on the
    ``2x``-supersampled pixel grid.
    """

    def __init__(self, track: Track, camera: Camera | None = None) -> None:
        self.track = track
        self.camera = camera or Camera()
        self.rays = CameraRays(self.camera)
        self.floor = FloorMap.of(track)

    def render(
        self,
        pose: Sequence[float],
        rng_or_seed: int | np.random.Generator | None = None,
        appearance: Appearance | None = None,
    ) -> np.ndarray:
        """One frame, uint8 ``(45, 80, 3)`` BGR, of the camera at ``pose`` ``[x, y, heading]``.

        ``appearance=None`` samples one from the generator. Same seed -> same frame, and
        ``render(p, seed) == render_batch([p], seed)[0]``.
        """
        rng = np.random.default_rng(rng_or_seed)
        apps = None if appearance is None else [appearance]
        return self._render(np.asarray(pose, float).reshape(1, 3), rng, apps)[0]

    def render_batch(
        self,
        poses: np.ndarray,
        seed: int | np.random.Generator | None = None,
        appearance: Appearance | Sequence[Appearance] | None = None,
        overrides: Mapping[str, Any] | None = None,
        chunk: int = 8,
    ) -> np.ndarray:
        """Frames uint8 ``(n, 45, 80, 3)`` BGR for poses ``(n, 3)``.

        ``appearance``: one for all frames, one per frame, or ``None`` to sample per frame;
        ``overrides`` replaces fields of every (sampled) appearance, e.g. ``{"light": 0.3}``.
        Frames are rendered ``chunk`` at a time (memory/speed trade-off); the output is
        deterministic for a given ``seed`` and ``chunk``.
        """
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        rng = np.random.default_rng(seed)
        n = len(poses)
        if appearance is None:
            apps = [Appearance.sample(rng, camera=self.camera) for _ in range(n)]
        elif isinstance(appearance, Appearance):
            apps = [appearance] * n
        else:
            apps = list(appearance)
            if len(apps) != n:
                raise ValueError(f"got {len(apps)} appearances for {n} poses")
        if overrides:
            apps = [dataclasses.replace(a, **overrides) for a in apps]
        out = np.empty((n, self.camera.height_px, self.camera.width, 3), np.uint8)
        for a in range(0, n, chunk):
            out[a : a + chunk] = self._render(poses[a : a + chunk], rng, apps[a : a + chunk])
        return out

    def _render(self, poses: np.ndarray, rng: np.random.Generator, apps: list[Appearance] | None) -> np.ndarray:
        """uint8 ``(n, H, W, 3)`` frames of poses ``(n, 3)``; per-frame randomness from ``rng``."""
        n = len(poses)
        if apps is None:
            apps = [Appearance.sample(rng, camera=self.camera) for _ in range(n)]
        A = stack_appearances(apps)
        cam, rays = self.camera, self.rays
        pitch = cam.pitch + A["pitch_offset"][:, None]
        height = cam.height + A["height_offset"][:, None]
        fov_scale = (np.tan((cam.hfov + A["hfov_offset"]) / 2) / np.tan(cam.hfov / 2)).astype(np.float32)[:, None]
        hits = rays.cast(poses, pitch, height, A["roll"][:, None], fov_scale)
        dist, tex = self.floor.lookup(hits.wx, hits.wy)
        surface = surface_colour(self.track, A, dist, tex, hits)
        # fade to background with distance and above the horizon
        fade = np.clip((hits.fwd - cam.max_range * 0.6) / (cam.max_range * 0.6), 0, 1)
        fade = np.where(hits.ground, fade, 1.0)[..., None]
        # everything below is smooth: continue at output resolution
        surface = rays.downsample(surface * (1 - fade))
        fade = rays.downsample(fade)
        shadow = lighting.shadows(A, rays.un, rays.vn)
        if shadow is not None:
            surface = surface * shadow[..., None]
        img = surface + lighting.background(A, rays.un, rays.vn, rng) * fade
        img = img * lighting.shade(A, rays.un, rays.vn)[..., None]
        img = img + (lighting.glare(A, rays.un, rays.vn, rng) * (1 - 0.7 * fade[..., 0]))[..., None]
        return expose(img.reshape(n, cam.height_px, cam.width, 3), A, rng)
