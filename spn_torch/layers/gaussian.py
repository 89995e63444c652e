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
