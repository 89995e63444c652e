"""Sum nodes per region of a tensorized SPN: ``K_out`` mixtures of the ``K_in`` products of each region."""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from spn_torch.layers.dense_reduce import choose_last, reduce_last
from spn_torch.semiring import Semiring


class RegionSumLayer(nn.Module):
    """``out_channels`` sum nodes at every region of a ``(height, width)`` grid.

    Sum ``o`` of region ``(h, w)`` mixes the ``in_channels`` products of that region with
    weights ``softmax(logits)[o, :]`` (``shared``: one ``(out_channels, in_channels)`` matrix
    for every region, i.e. a 1x1 convolution in log space) or ``softmax(logits)[h, w, o, :]``
    (per-region weights ``(height, width, out_channels, in_channels)``).

    The sum-product pass is one batched matmul in linear space around the per-region maximum
    (``m + log(exp(x - m) @ w^T)``, the log-sum-exp trick); the max-product pass materializes
    ``(batch, height, width, out_channels, in_channels)`` and reduces it. :meth:`backtrack` is
    the top-down step of MPE and of sampling.

    Args:
        height, width: the grid; in_channels, out_channels: channel counts.
        shared: share the weights across regions.
        logits: optional initial logits of the weight shape (default zeros: uniform weights).
    """

    def __init__(self, height: int, width: int, in_channels: int, out_channels: int, shared: bool,
                 logits: Optional[Tensor] = None) -> None:
        super().__init__()
        assert height >= 1 and width >= 1 and in_channels >= 1 and out_channels >= 1, "bad region sum size"
        self.height: int = int(height)
        self.width: int = int(width)
        self.in_channels: int = int(in_channels)
        self.out_channels: int = int(out_channels)
        self.shared: bool = bool(shared)
        shape = (self.out_channels, self.in_channels) if self.shared else (
            self.height, self.width, self.out_channels, self.in_channels)
        if logits is None:
            logits = torch.zeros(shape)
        assert tuple(logits.shape) == shape, f"sum logits must be {shape}, got {tuple(logits.shape)}"
        self.logits = nn.Parameter(logits.clone())

    def log_weights(self) -> Tensor:
        """Normalized log-weights, the shape of ``logits`` (each sum node's weights sum to one)."""
        return torch.log_softmax(self.logits, dim=-1)

    def linear_weights(self, log_weights: Tensor) -> Tensor:
        """The weights as the sum-product pass multiplies them: ``(in, out)`` shared, ``(h, w, out, in)`` per
        region, floored at 1e-30 (so ``exp(x - m) @ w`` >= 1e-30: the largest child gives 1)."""
        w = torch.exp(log_weights).clamp_min(1e-30)
        return w.t().contiguous() if self.shared else w

    def forward(self, x: Tensor, semiring: Semiring, log_weights: Tensor, weights: Optional[Tensor] = None) -> Tensor:
        """``(batch, height, width, in_channels) -> (batch, height, width, out_channels)`` log-values.

        ``weights``: :meth:`linear_weights` precomputed (a frozen network keeps them), else derived;
        only the sum-product pass reads them.
        """
        torch._assert(x.dim() == 4 and x.shape[1] == self.height and x.shape[2] == self.width
                      and x.shape[3] == self.in_channels, "region sum input has the wrong shape")
        if semiring == Semiring.SUM_PRODUCT:
            # the shift m cancels in the value and in the gradient, so it needs no backward pass
            m = x.detach().amax(dim=-1, keepdim=True)
            e = torch.exp(x - m)
            w = self.linear_weights(log_weights) if weights is None else weights
            if self.shared:
                y = torch.matmul(e, w)
            else:  # one batched matmul per region (einsum puts the regions in the batch dimension)
                y = torch.einsum("bhwi,hwoi->bhwo", e, w)
            return torch.log(y) + m  # y >= 1e-30 (floored weights), so the log stays finite
        return reduce_last(x.unsqueeze(-2) + log_weights, semiring)

    def selected_log_weights(self, chosen: Tensor, log_weights: Tensor) -> Tensor:
        """Log-weights ``(batch, height, width, in_channels)`` of the sum node ``chosen``
        ``(batch, height, width)`` of every region."""
        if self.shared:
            return log_weights.index_select(0, chosen.reshape(-1)).view(
                chosen.shape[0], self.height, self.width, self.in_channels)
        lw = log_weights.unsqueeze(0).expand(chosen.shape[0], -1, -1, -1, -1)
        idx = chosen.view(chosen.shape[0], self.height, self.width, 1, 1).expand(-1, -1, -1, 1, self.in_channels)
        return lw.gather(3, idx).squeeze(3)

    def backtrack(self, x: Tensor, chosen: Tensor, sample: bool, log_weights: Tensor) -> Tensor:
        """Top-down: the child (input channel) ``(batch, height, width)`` int64 that the active sum
        node ``chosen`` ``(batch, height, width)`` of each region follows, given this layer's
        upward input ``x`` ``(batch, height, width, in_channels)``: the best child (``sample=False``,
        on max-product values: MPE) or one drawn with probability ``w_j S_j`` (``sample=True``, on
        sum-product values)."""
        return choose_last(x + self.selected_log_weights(chosen, log_weights), sample)

    def edge_counts(self, chosen: Tensor, child: Tensor, weight: Tensor) -> Tensor:
        """How often each edge is followed, the shape of ``logits``: ``chosen``/``child``
        ``(batch, height, width)`` from :meth:`backtrack`, ``weight`` ``(batch,)`` per-row weights."""
        batch = chosen.shape[0]
        w = weight.view(batch, 1, 1).expand(batch, self.height, self.width).reshape(-1)
        edge = chosen * self.in_channels + child
        if self.shared:
            flat = torch.zeros(self.out_channels * self.in_channels, dtype=weight.dtype, device=weight.device)
            return flat.index_add_(0, edge.reshape(-1), w).view(self.out_channels, self.in_channels)
        pos = torch.arange(self.height * self.width, device=edge.device).view(1, self.height, self.width)
        flat_index = pos * (self.out_channels * self.in_channels) + edge
        size = self.height * self.width * self.out_channels * self.in_channels
        flat = torch.zeros(size, dtype=weight.dtype, device=weight.device)
        return flat.index_add_(0, flat_index.reshape(-1), w).view(self.height, self.width, self.out_channels, self.in_channels)
