"""The appearance of a raw camera frame: what binarization throws away, and a density over it.

The default preprocessing binarizes every frame (Otsu), so the pixel network never sees the
light level, the colours or the contrast of a frame: a dark frame binarizes like a bright one.
:func:`frame_features` condenses the raw frame into appearance features, and
:class:`FrameAppearance` models them with a Gaussian
(:class:`~spn_torch.layers.gaussian.MultivariateGaussian`, low rank plus diagonal) beside the pixel network: the
policy's frame model is the product ``P(pixels) * p(features)``, an SPN whose root product has
the pixel network and the Gaussian as children, so ``log P(frame) = log P(pixels) + log
p(features)`` (docs/probabilistic.md, "Out-of-distribution detection"). The class posterior
is untouched (the Gaussian does not depend on the action).

The numpy twin for the robot is ``deploy/numpy_frame_stats.py`` (same formulas, float64, same
feature order; a parity test holds them together).

Features, in this order:

* the log colour of a coarse grid: the frame cut into ``grid = (rows, cols)`` cells (they must
  divide 45 and 80), per cell and channel ``log(1/255 + mean/255)`` (rows, cols, B G R;
  ``rows * cols * 3`` numbers). The logarithm turns the light level (a factor on every
  channel) into a shift;
* the edge energy of the same grid: per cell ``log(1/255 + mean(|dx| + |dy|))`` of the grey
  level ``g`` below, ``dx`` / ``dy`` the differences to the right / lower neighbour (the last
  column / row repeats the one before; ``rows * cols`` numbers). Tape has sharp edges and the
  sensor adds grain; a smooth blob over the lens (a hand, a sheet) has neither;
  (version 2; version 3, the default since 2026-12-22, puts the texture grid in its place: per
  cell ``log(0.1/255 + mean|4 g - g_up - g_down - g_left - g_right|)``, the Laplacian of ``g``
  with the border pixels repeated: second differences ignore smooth shading and measure the
  fine structure, sensor grain and sharp tape edges, which a smooth blob over the lens lacks);
* :data:`GLOBAL_NAMES` with ``g = (B + G + R) / 765`` the grey level in [0, 1]: ``grey_std``
  (standard deviation of ``g``), ``otsu_threshold`` (Otsu's threshold of ``B + G + R``, / 765,
  first maximum), ``otsu_separation`` (Otsu's between-class variance over the total variance,
  in [0, 1], 0 for a flat frame: how two-toned the frame is), ``top_minus_bottom`` (mean ``g``
  of the upper half minus that of the lower half).
"""

from __future__ import annotations

from typing import Any, Dict, List, Tuple

import numpy as np
import torch
from torch import Tensor, nn

from spn_torch.layers.gaussian import MultivariateGaussian, fit_low_rank_gaussian, fit_multivariate_gaussian

GLOBAL_NAMES: List[str] = ["grey_std", "otsu_threshold", "otsu_separation", "top_minus_bottom"]
#: version 2 added the edge-energy grid (version 1: colour grid and global statistics only);
#: version 3 (the default) has the Laplacian texture grid in its place
VERSION_NAMES: Dict[int, str] = {2: "frame_features/2", 3: "frame_features/3"}
DEFAULT_VERSION = 3
EDGE_FLOOR = 1.0 / 255.0
#: the texture grid's floor, a tenth of a grey level (chosen on tuning seeds, docs/probabilistic.md)
TEXTURE_FLOOR = 0.1 / 255.0
#: the default grid (cells of 3 x 5 pixels) and covariance shrinkage (1: diagonal), chosen on
#: shifts other than those of the issue's targets (docs/probabilistic.md)
DEFAULT_GRID: Tuple[int, int] = (15, 16)
DEFAULT_SHRINKAGE = 1.0
#: the default low-rank part (2026-12-22, with features version 3): 20 factors of the
#: standardized features, each eigenvalue capped at 3, shrunk 0.4 towards the diagonal model
#: (version 2 had 40 factors); chosen on hand / dark frames of tuning seeds 3000-3002, false
#: alarms on unseen worlds and the share of dark frames flagged at the threshold of the
#: calibration frames (>= 90 %: without shrinkage only 18-69 % were), training seeds 0-2
#: (docs/probabilistic.md). ``rank=0`` gives the diagonal model.
DEFAULT_RANK = 20
DEFAULT_MAX_RATIO = 3.0
DEFAULT_LOW_RANK_SHRINKAGE = 0.4


def num_features(grid: Tuple[int, int]) -> int:
    """Length of the feature vector of :func:`frame_features` for ``grid``."""
    return int(grid[0]) * int(grid[1]) * 4 + len(GLOBAL_NAMES)


def check_grid(grid: Tuple[int, int], height: int = 45, width: int = 80) -> None:
    """A clear error unless ``grid`` = (rows, cols) cuts ``height x width`` into equal cells."""
    rows, cols = int(grid[0]), int(grid[1])
    if rows < 1 or cols < 1 or height % rows or width % cols:
        raise ValueError(f"appearance grid {tuple(grid)} must divide the frame {height} x {width} into equal cells")


def frame_features(frames: Tensor, grid_rows: int, grid_cols: int, version: int = 3) -> Tensor:
    """float64 ``(batch, rows * cols * 4 + 4)`` features of uint8 BGR frames ``(batch, H, W, 3)``:
    colour grid ``(rows * cols * 3)``, texture grid (``version`` 3) or edge grid (2)
    ``(rows * cols)``, :data:`GLOBAL_NAMES` ``(4)``."""
    batch, height, width = frames.shape[0], frames.shape[1], frames.shape[2]
    levels = 766  # B + G + R takes the integer values 0..765
    x = frames.to(torch.float64)
    h, w = height // grid_rows, width // grid_cols
    cells = x.reshape(batch, grid_rows, h, width * 3).sum(2).reshape(batch, grid_rows, grid_cols, w, 3).sum(3) / float(h * w)
    colour = torch.log(cells / 255.0 + 1.0 / 255.0).reshape(batch, -1)
    s = x[..., 0] + x[..., 1] + x[..., 2]  # (batch, H, W) integers 0..765, exact in float64
    n = float(height * width)
    g = s / 765.0
    flat = g.reshape(batch, -1)
    mean = flat.mean(1)
    std = (flat - mean.unsqueeze(1)).pow(2).mean(1).sqrt()
    codes = s.reshape(batch, -1).to(torch.int64)
    hist = torch.zeros(batch, levels, dtype=torch.float64).scatter_add_(1, codes, torch.ones_like(codes, dtype=torch.float64))
    p = hist / n
    idx = torch.arange(levels, dtype=torch.float64)
    omega = p.cumsum(1)
    mu = (p * idx).cumsum(1)
    mu_t = mu[:, -1:]
    denom = omega * (1.0 - omega)
    between = torch.where(denom > 1e-12, (mu_t * omega - mu).pow(2) / denom.clamp_min(1e-12), torch.zeros_like(denom))
    best = between.max(1)
    total = (p * (idx.unsqueeze(0) - mu_t).pow(2)).sum(1)
    separation = torch.where(total > 1e-12, best.values / total.clamp_min(1e-12), torch.zeros_like(total))
    threshold = best.indices.to(torch.float64) / 765.0
    half = height // 2
    top_minus_bottom = g[:, :half].reshape(batch, -1).mean(1) - g[:, half:].reshape(batch, -1).mean(1)
    glob = torch.stack([std, threshold, separation, top_minus_bottom], 1)
    if version == 3:
        rows_p = torch.cat([g[:, :1], g, g[:, -1:]], 1)  # (batch, H + 2, W), border rows repeated
        cols_p = torch.cat([g[:, :, :1], g, g[:, :, -1:]], 2)  # (batch, H, W + 2)
        lap = (4.0 * g - rows_p[:, :-2] - rows_p[:, 2:] - cols_p[:, :, :-2] - cols_p[:, :, 2:]).abs()
        cell_lap = lap.reshape(batch, grid_rows, h, width).sum(2).reshape(batch, grid_rows, grid_cols, w).sum(3) / float(h * w)
        texture = torch.log(cell_lap + 0.1 / 255.0).reshape(batch, -1)  # TEXTURE_FLOOR (TorchScript takes no float globals)
        return torch.cat([colour, texture, glob], 1)
    if version != 2:
        raise ValueError(f"frame_features: version must be 2 or 3, got {version}")
    dx = (g[:, :, 1:] - g[:, :, :-1]).abs()
    dy = (g[:, 1:] - g[:, :-1]).abs()
    energy = torch.cat([dx, dx[:, :, -1:]], 2) + torch.cat([dy, dy[:, -1:]], 1)  # (batch, H, W)
    cell_energy = energy.reshape(batch, grid_rows, h, width).sum(2).reshape(batch, grid_rows, grid_cols, w).sum(3) / float(h * w)
    edges = torch.log(cell_energy + 1.0 / 255.0).reshape(batch, -1)  # EDGE_FLOOR (TorchScript takes no float globals)
    return torch.cat([colour, edges, glob], 1)


class FrameAppearance(nn.Module):
    """``log p(features(frame))`` ``(batch,)``: a Gaussian over :func:`frame_features`.

    ``FrameAppearance()`` (no density) is the empty model: 0 for every frame (a policy without
    an appearance model, as before it existed).

    Args:
        density: a :class:`MultivariateGaussian` over ``num_features(grid)`` numbers, or None.
        grid: (rows, cols) of the colour grid.
        version: the features' version, 3 (texture grid) or 2 (edge grid).
    """

    def __init__(self, density: MultivariateGaussian | None = None, grid: Tuple[int, int] = DEFAULT_GRID,
                 version: int = DEFAULT_VERSION) -> None:
        super().__init__()
        check_grid(grid)
        if version not in VERSION_NAMES:
            raise ValueError(f"appearance features version must be one of {sorted(VERSION_NAMES)}, got {version}")
        self.version: int = int(version)
        if density is not None and density.dim != num_features(grid):
            raise ValueError(f"appearance density has {density.dim} features, grid {tuple(grid)} gives {num_features(grid)}")
        self.enabled: bool = density is not None
        self.grid_rows: int = int(grid[0])
        self.grid_cols: int = int(grid[1])
        self.density = density if density is not None else MultivariateGaussian(torch.zeros(0), torch.zeros(0, 0))

    def forward(self, frames: Tensor) -> Tensor:
        """uint8 ``(batch, 45, 80, 3)`` BGR -> float64 ``(batch,)`` log-density (0 when empty)."""
        if not self.enabled:
            return torch.zeros(frames.shape[0], dtype=torch.float64)
        return self.density(frame_features(frames, self.grid_rows, self.grid_cols, self.version))

    def describe(self) -> Dict[str, Any]:
        """JSON-ready summary for the metadata and ``metrics.json``."""
        if not self.enabled:
            return {"enabled": False}
        cov = ("low rank + diagonal" if self.density.rank else "diagonal") if self.density.diagonal else "full"
        return {"enabled": True, "features": VERSION_NAMES[self.version], "grid": [self.grid_rows, self.grid_cols],
                "num_features": int(self.density.dim), "covariance": cov, "rank": int(self.density.rank)}

    def arrays(self) -> Dict[str, np.ndarray]:
        """The arrays ``policy.npz`` carries for ``deploy/numpy_frame_stats.py`` (empty when disabled)."""
        if not self.enabled:
            return {}
        return {"appearance_version": np.array(VERSION_NAMES[self.version]),
                "appearance_grid": np.array([self.grid_rows, self.grid_cols], dtype=np.int64),
                "appearance_mean": self.density.mean.numpy().astype(np.float64),
                "appearance_whiten": self.density.whiten.numpy().astype(np.float64),
                "appearance_log_norm": np.array(self.density.log_norm, dtype=np.float64),
                **({"appearance_lowrank": self.density.lowrank.numpy().astype(np.float64)} if self.density.rank else {})}


def fit_frame_appearance(frames: np.ndarray, grid: Tuple[int, int] = DEFAULT_GRID,
                         shrinkage: float = DEFAULT_SHRINKAGE, batch: int = 512, rank: int = DEFAULT_RANK,
                         max_ratio: float = DEFAULT_MAX_RATIO,
                         low_rank_shrinkage: float = DEFAULT_LOW_RANK_SHRINKAGE,
                         version: int = DEFAULT_VERSION) -> FrameAppearance:
    """:class:`FrameAppearance` of uint8 frames ``(n, 45, 80, 3)`` (training frames), closed form.

    ``rank > 0``: low rank plus diagonal (:func:`~spn_torch.layers.gaussian.fit_low_rank_gaussian`
    with ``max_ratio`` and ``low_rank_shrinkage``; ``shrinkage`` unused); ``rank = 0``: the
    maximum-likelihood Gaussian shrunk by ``shrinkage`` towards its diagonal (1: diagonal).
    ``version``: the features (3 texture grid, 2 edge grid)."""
    check_grid(grid)
    if version not in VERSION_NAMES:
        raise ValueError(f"appearance features version must be one of {sorted(VERSION_NAMES)}, got {version}")
    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[1:] != (45, 80, 3) or len(frames) < 2:
        raise ValueError(f"fit_frame_appearance needs uint8 frames (n >= 2, 45, 80, 3), got {frames.dtype} {frames.shape}")
    feats = torch.cat([frame_features(torch.from_numpy(np.ascontiguousarray(frames[i : i + batch])), int(grid[0]), int(grid[1]), int(version))
                       for i in range(0, len(frames), batch)])
    if rank > 0:
        return FrameAppearance(fit_low_rank_gaussian(feats, rank, max_ratio, low_rank_shrinkage), grid, version)
    return FrameAppearance(fit_multivariate_gaussian(feats, shrinkage), grid, version)
