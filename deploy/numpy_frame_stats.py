"""numpy evaluator of a policy's appearance model: ``log p(features(frame))`` (no torch).

The twin of ``spn_torch/lane/frame_stats.py`` (same features, same order, float64): a Gaussian
over the log colours and the texture (Laplacian) energy of a coarse grid and four global statistics of
the raw frame (``frame_features/3``; files of version 2, with the first-difference edge grid in its
place, and of version 1, with neither, are scored as written), stored in
``policy.npz`` as ``appearance_version``, ``appearance_grid`` (rows, cols),
``appearance_mean`` ``(d,)``, ``appearance_whiten`` (``(d,)`` per-feature inverse standard
deviations, or ``(d, d)`` the inverse lower Cholesky factor of the covariance) and
``appearance_log_norm``, and for a low-rank-plus-diagonal model ``appearance_lowrank`` ``(k, d)``
(the quadratic form is then ``|u|^2 - |lowrank u|^2``, ``u`` the whitened features; files
without it: ``|u|^2``). A policy file without these arrays has no appearance model (0).
"""

from __future__ import annotations

import numpy as np

from deploy.spec import PolicyFormatError

FEATURES_VERSION = "frame_features/3"
#: the versions this file evaluates: name -> version number (1 no cell grid beside the colours,
#: 2 the edge grid, 3 the texture grid)
VERSIONS = {"frame_features/1": 1, "frame_features/2": 2, "frame_features/3": 3}
_EDGE_FLOOR = 1.0 / 255.0
_TEXTURE_FLOOR = 0.1 / 255.0
_LEVELS = 766


def frame_features(frames: np.ndarray, rows: int, cols: int, version: int = 3) -> np.ndarray:
    """float64 ``(batch, rows * cols * 4 + 4)`` features of uint8 BGR frames ``(batch, H, W, 3)``:
    colour grid, texture grid (``version`` 3) or edge grid (2), global statistics (version 1: no
    cell grid beside the colours, ``rows * cols * 3 + 4``)."""
    batch, height, width = frames.shape[:3]
    x = frames.astype(np.float64)
    h, w = height // rows, width // cols
    cells = x.reshape(batch, rows, h, width * 3).sum(2).reshape(batch, rows, cols, w, 3).sum(3) / float(h * w)
    colour = np.log(cells / 255.0 + 1.0 / 255.0).reshape(batch, -1)
    s = x[..., 0] + x[..., 1] + x[..., 2]  # integers 0..765, exact in float64
    g = s / 765.0
    flat = g.reshape(batch, -1)
    mean = flat.mean(1)
    std = np.sqrt(((flat - mean[:, None]) ** 2).mean(1))
    codes = s.reshape(batch, -1).astype(np.intp)
    offsets = (np.arange(batch, dtype=np.intp) * _LEVELS)[:, None]
    hist = np.bincount((codes + offsets).ravel(), minlength=batch * _LEVELS).reshape(batch, _LEVELS).astype(np.float64)
    p = hist / float(height * width)
    idx = np.arange(_LEVELS, dtype=np.float64)
    omega = np.cumsum(p, 1)
    mu = np.cumsum(p * idx, 1)
    mu_t = mu[:, -1:]
    denom = omega * (1.0 - omega)
    with np.errstate(divide="ignore", invalid="ignore"):
        between = np.where(denom > 1e-12, (mu_t * omega - mu) ** 2 / np.maximum(denom, 1e-12), 0.0)
    best = between.argmax(1)
    total = (p * (idx[None] - mu_t) ** 2).sum(1)
    best_val = between[np.arange(batch), best]
    separation = np.where(total > 1e-12, best_val / np.maximum(total, 1e-12), 0.0)
    threshold = best.astype(np.float64) / 765.0
    half = height // 2
    top_minus_bottom = g[:, :half].reshape(batch, -1).mean(1) - g[:, half:].reshape(batch, -1).mean(1)
    glob = np.stack([std, threshold, separation, top_minus_bottom], 1)
    if version == 1:
        return np.concatenate([colour, glob], 1)
    if version == 3:
        rows_p = np.concatenate([g[:, :1], g, g[:, -1:]], 1)
        cols_p = np.concatenate([g[:, :, :1], g, g[:, :, -1:]], 2)
        lap = np.abs(4.0 * g - rows_p[:, :-2] - rows_p[:, 2:] - cols_p[:, :, :-2] - cols_p[:, :, 2:])
        cell_lap = lap.reshape(batch, rows, h, width).sum(2).reshape(batch, rows, cols, w).sum(3) / float(h * w)
        return np.concatenate([colour, np.log(cell_lap + _TEXTURE_FLOOR).reshape(batch, -1), glob], 1)
    dx = np.abs(g[:, :, 1:] - g[:, :, :-1])
    dy = np.abs(g[:, 1:] - g[:, :-1])
    energy = np.concatenate([dx, dx[:, :, -1:]], 2) + np.concatenate([dy, dy[:, -1:]], 1)
    cell_energy = energy.reshape(batch, rows, h, width).sum(2).reshape(batch, rows, cols, w).sum(3) / float(h * w)
    return np.concatenate([colour, np.log(cell_energy + _EDGE_FLOOR).reshape(batch, -1), glob], 1)


class NumpyAppearance:
    """``log p(features(frame))`` ``(batch,)`` from a ``policy.npz``'s ``appearance_*`` arrays."""

    def __init__(self, arrays: dict, source: str = "policy.npz") -> None:
        version = str(arrays["appearance_version"])
        if version not in VERSIONS:
            raise PolicyFormatError(f"{source}: appearance_version is {version!r}, expected one of {sorted(VERSIONS)}")
        self.version = VERSIONS[version]
        for key in ("appearance_grid", "appearance_mean", "appearance_whiten", "appearance_log_norm"):
            if key not in arrays:
                raise PolicyFormatError(f"{source}: missing array {key!r} (appearance model)")
        grid = np.asarray(arrays["appearance_grid"]).astype(np.int64).ravel()
        if grid.shape != (2,) or grid.min() < 1 or 45 % grid[0] or 80 % grid[1]:
            raise PolicyFormatError(f"{source}: appearance_grid {grid.tolist()} must divide the 45 x 80 frame")
        self.rows, self.cols = int(grid[0]), int(grid[1])
        self.mean = np.asarray(arrays["appearance_mean"], dtype=np.float64).ravel()
        self.whiten = np.asarray(arrays["appearance_whiten"], dtype=np.float64)
        self.log_norm = float(arrays["appearance_log_norm"])
        d = self.rows * self.cols * (3 if self.version == 1 else 4) + 4
        if self.mean.shape != (d,) or self.whiten.shape not in ((d,), (d, d)):
            raise PolicyFormatError(f"{source}: appearance_mean {self.mean.shape} / appearance_whiten {self.whiten.shape} "
                                    f"do not fit the grid's {d} features")
        self.lowrank = np.asarray(arrays["appearance_lowrank"], dtype=np.float64) if "appearance_lowrank" in arrays else None
        if self.lowrank is not None and (self.lowrank.ndim != 2 or self.lowrank.shape[1] != d or self.whiten.ndim != 1):
            raise PolicyFormatError(f"{source}: appearance_lowrank {self.lowrank.shape} must be (k, {d}) beside a ({d},) "
                                    "appearance_whiten")

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        centred = frame_features(frames, self.rows, self.cols, self.version) - self.mean[None]
        u = centred * self.whiten[None] if self.whiten.ndim == 1 else centred @ self.whiten.T
        if self.lowrank is not None:
            p = u @ self.lowrank.T
            return -0.5 * ((u * u).sum(1) - (p * p).sum(1)) - self.log_norm
        return -0.5 * (u * u).sum(1) - self.log_norm
