"""All Gaussian leaves of a network, evaluated in one vectorized expression per pass."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from spn_torch.logspace import HALF_LOG_2PI
from spn_torch.semiring import Semiring


class GaussianLeafLayer(nn.Module):
    """``num_leaves`` univariate Gaussians N(x[var[i]]; mean[i], exp(log_std[i])^2).

    Args:
        var: ``(num_leaves,)`` variable index of each leaf.
        mean: ``(num_leaves,)`` means.
        std: ``(num_leaves,)`` standard deviations (positive).
    """

    def __init__(self, var: Tensor, mean: Tensor, std: Tensor) -> None:
        super().__init__()
        assert var.shape == mean.shape == std.shape and var.dim() == 1, "var, mean, std must be (num_leaves,)"
        assert bool((std > 0).all()), "Gaussian leaves need positive std"
        self.kind: str = "gaussian"
        self.num_leaves: int = int(var.shape[0])
        self.half_log_2pi: float = HALF_LOG_2PI
        self.register_buffer("var", var.long())
        self.mean = nn.Parameter(mean.clone(), requires_grad=False)
        self.log_std = nn.Parameter(std.log(), requires_grad=False)

    def forward(self, x_t: Tensor, missing_t: Tensor, semiring: Semiring) -> Tensor:
        """Log-densities ``(num_leaves, batch)`` (node-major).

        Args:
            x_t: ``(num_vars, batch)`` values (float or integer).
            missing_t: ``(num_vars, batch)`` bool; a missing variable gives 0 (sum-product) or
                the density at the mean (max-product).
            semiring: a :class:`~spn_torch.semiring.Semiring`.
        """
        miss = missing_t.index_select(0, self.var)
        xs = x_t.index_select(0, self.var).to(self.mean.dtype)
        xs = torch.where(miss, torch.zeros_like(xs), xs)  # NaN inputs must not reach the gradient
        z = (xs - self.mean.unsqueeze(1)) * torch.exp(-self.log_std).unsqueeze(1)
        out = -0.5 * z * z - (self.log_std + self.half_log_2pi).unsqueeze(1)
        if semiring == Semiring.MAX_PRODUCT:
            fill = (-self.log_std - self.half_log_2pi).unsqueeze(1).expand_as(out)
        else:
            fill = torch.zeros_like(out)
        return torch.where(miss, fill, out)

    def choose(self, batch: int, noise: bool) -> Tensor:
        """Value per leaf, ``(num_leaves, batch)``: the mean (MPE) or a draw (``noise``)."""
        drawn = self.mean.detach().unsqueeze(1).expand(self.num_leaves, batch)
        if noise:
            drawn = drawn + torch.randn_like(drawn) * torch.exp(self.log_std.detach()).unsqueeze(1)
        return drawn


class MultivariateGaussian(nn.Module):
    """A Gaussian density N(z; mean, cov) over a feature vector of ``dim`` numbers.

    A leaf over ``dim`` continuous variables: a product node with the rest of a network keeps it
    a valid SPN (its scope is disjoint from the rest). Stored as the mean and ``whiten = L^-1``,
    ``L`` the lower Cholesky factor of ``cov`` (``(dim, dim)``; for a diagonal covariance only
    its diagonal ``(dim,)``, one per-feature scale), so a pass is one matrix (or elementwise)
    product: ``log N = -0.5 |L^-1 (z - mean)|^2 - sum log diag(L) - dim/2 log 2 pi``.

    ``dim = 0`` is the empty density (log 1 = 0 for every row): the placeholder of a model that
    has none.

    Low rank plus diagonal (``factor_basis`` given, ``cov`` then the ``(dim,)`` diagonal ``S``):
    ``cov = S^1/2 (I + B^T diag(gain) B) S^1/2`` with ``B`` ``(rank, dim)`` orthonormal rows and
    ``gain >= 0`` ``(rank,)``. By Woodbury the inverse is ``S^-1/2 (I - B^T diag(gain / (1 +
    gain)) B) S^-1/2``, so with ``u = S^-1/2 (z - mean)`` (``whiten`` the ``(dim,)`` scales) a
    pass is ``|u|^2 - |F u|^2``, ``F = diag(sqrt(gain / (1 + gain))) B`` (the buffer
    ``lowrank``, ``(rank, dim)``): ``rank * dim`` multiply-adds beside the diagonal model's
    ``dim``, and ``log det cov = sum log S + sum log(1 + gain)``.

    Args:
        mean: ``(dim,)``.
        cov: ``(dim, dim)`` symmetric positive definite, or ``(dim,)`` variances (diagonal).
        factor_basis: ``(rank, dim)`` orthonormal rows, or None (no low-rank part).
        factor_gain: ``(rank,)`` non-negative gains (with ``factor_basis``).
    """

    def __init__(self, mean: Tensor, cov: Tensor, factor_basis: Tensor | None = None,
                 factor_gain: Tensor | None = None) -> None:
        super().__init__()
        mean = mean.to(torch.float64).reshape(-1)
        dim = int(mean.shape[0])
        cov = cov.to(torch.float64)
        self.dim: int = dim
        self.diagonal: bool = cov.dim() == 1
        if self.diagonal:
            if cov.shape[0] != dim or not bool((cov > 0).all()):
                raise ValueError(f"MultivariateGaussian: variances must be ({dim},) and positive")
            whiten = cov.rsqrt()
            log_norm = float(0.5 * cov.log().sum()) + dim * HALF_LOG_2PI
        elif dim:
            chol, info = torch.linalg.cholesky_ex(cov.reshape(dim, dim))
            if int(info) != 0:
                raise ValueError("MultivariateGaussian: cov is not positive definite")
            whiten = torch.linalg.solve_triangular(chol, torch.eye(dim, dtype=torch.float64), upper=False)
            log_norm = float(torch.log(torch.diagonal(chol)).sum()) + dim * HALF_LOG_2PI
        else:
            whiten = torch.zeros(0, 0, dtype=torch.float64)
            log_norm = 0.0
        lowrank = torch.zeros(0, dim, dtype=torch.float64)
        if factor_basis is not None:
            if not self.diagonal or factor_gain is None:
                raise ValueError("MultivariateGaussian: factor_basis needs (dim,) variances and factor_gain")
            basis = factor_basis.to(torch.float64)
            gain = factor_gain.to(torch.float64).reshape(-1)
            rank = int(gain.shape[0])
            if basis.shape != (rank, dim) or not bool((gain >= 0).all()):
                raise ValueError(f"MultivariateGaussian: factor_basis must be ({rank}, {dim}) and factor_gain >= 0")
            if rank and not torch.allclose(basis @ basis.t(), torch.eye(rank, dtype=torch.float64), atol=1e-8):
                raise ValueError("MultivariateGaussian: factor_basis rows must be orthonormal")
            lowrank = (gain / (1.0 + gain)).sqrt().unsqueeze(1) * basis
            log_norm += float(0.5 * torch.log1p(gain).sum())
        self.rank: int = int(lowrank.shape[0])
        self.register_buffer("mean", mean.clone())
        self.register_buffer("whiten", whiten)
        self.register_buffer("lowrank", lowrank)
        self.log_norm: float = log_norm

    def forward(self, z: Tensor) -> Tensor:
        """Log-densities ``(batch,)`` float64 of feature rows ``z`` ``(batch, dim)``."""
        if self.dim == 0:
            return torch.zeros(z.shape[0], dtype=torch.float64)
        centred = z.to(torch.float64) - self.mean.unsqueeze(0)
        u = centred * self.whiten.unsqueeze(0) if self.diagonal else centred @ self.whiten.t()
        if self.rank > 0:  # low rank plus diagonal: |u|^2 - |F u|^2
            return -0.5 * ((u * u).sum(1) - (u @ self.lowrank.t()).pow(2).sum(1)) - self.log_norm
        return -0.5 * (u * u).sum(1) - self.log_norm


def fit_multivariate_gaussian(z: Tensor, shrinkage: float = 0.0, min_var: float = 1e-8) -> MultivariateGaussian:
    """Maximum-likelihood :class:`MultivariateGaussian` of rows ``z`` ``(n, dim)``, regularized.

    The covariance is the ML one shrunk towards its diagonal, ``(1 - shrinkage) S + shrinkage
    diag(S)``, each variance floored at ``min_var`` (a feature constant over the rows must not
    make the density a spike). ``shrinkage = 1`` gives the diagonal model (stored as such).
    """
    z = z.to(torch.float64)
    if z.dim() != 2 or z.shape[0] < 2:
        raise ValueError(f"fit_multivariate_gaussian needs (n >= 2, dim) rows, got {tuple(z.shape)}")
    if not 0.0 <= shrinkage <= 1.0:
        raise ValueError(f"shrinkage must be in [0, 1], got {shrinkage}")
    if not min_var > 0:
        raise ValueError(f"min_var must be > 0, got {min_var}")
    if not bool(torch.isfinite(z).all()):
        raise ValueError("fit_multivariate_gaussian: rows must be finite")
    mean = z.mean(0)
    centred = z - mean
    s = centred.t() @ centred / z.shape[0]
    var = torch.diagonal(s).clamp_min(min_var)
    if shrinkage == 1.0:
        return MultivariateGaussian(mean, var)
    cov = (1.0 - shrinkage) * s
    cov = cov - torch.diag(torch.diagonal(cov)) + torch.diag(var)  # diagonal: the floored variances
    return MultivariateGaussian(mean, cov)


def fit_low_rank_gaussian(z: Tensor, rank: int, max_ratio: float = 3.0, shrinkage: float = 0.5,
                          min_var: float = 1e-8) -> MultivariateGaussian:
    """A low-rank-plus-diagonal :class:`MultivariateGaussian` of rows ``z`` ``(n, dim)``, closed form.

    Probabilistic PCA of the standardized rows: with ``v`` the per-feature variances (floored at
    ``min_var``), ``C`` the correlation matrix of ``u = (z - mean) / sqrt(v)`` and ``l_1 >= l_2
    >= ...`` its eigenvalues (eigenvectors the rows of ``B``), the ML model keeps ``rank`` of
    them and gives the rest their mean ``s2``. Two regularizers: each kept eigenvalue is capped
    at ``max_ratio`` (a direction of the training frames' spread, such as the light level, may
    not swallow a shift along it) and everything is shrunk towards the diagonal model,
    ``l -> (1 - shrinkage) l + shrinkage``, ``s2`` likewise (``shrinkage = 1``: the diagonal
    model). Covariance ``v^1/2 (s2 I + B^T diag(l - s2) B) v^1/2``.
    """
    z = z.to(torch.float64)
    if z.dim() != 2 or z.shape[0] < 2:
        raise ValueError(f"fit_low_rank_gaussian needs (n >= 2, dim) rows, got {tuple(z.shape)}")
    dim = int(z.shape[1])
    if not 0 <= int(rank) < dim:
        raise ValueError(f"rank must be in [0, {dim}), got {rank}")
    if not 0.0 <= shrinkage <= 1.0 or not max_ratio >= 1.0 or not min_var > 0:
        raise ValueError(f"need 0 <= shrinkage <= 1, max_ratio >= 1, min_var > 0; got {shrinkage}, {max_ratio}, {min_var}")
    if not bool(torch.isfinite(z).all()):
        raise ValueError("fit_low_rank_gaussian: rows must be finite")
    rank = int(rank)
    mean = z.mean(0)
    var = (z - mean).pow(2).mean(0).clamp_min(min_var)
    u = (z - mean) / var.sqrt()
    evals, evecs = torch.linalg.eigh(u.t() @ u / z.shape[0])  # ascending
    evals, evecs = evals.flip(0).clamp_min(0.0), evecs.flip(1)
    s2 = max((1.0 - shrinkage) * float(evals[rank:].mean()) + shrinkage, 1e-6)  # fewer rows than features: floored
    kept = ((1.0 - shrinkage) * evals[:rank].clamp_max(max_ratio) + shrinkage).clamp_min(s2)
    return MultivariateGaussian(mean, var * s2, evecs[:, :rank].t().contiguous(), kept / s2 - 1.0)
