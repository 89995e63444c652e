"""Per-pixel categorical leaves of a tensorized SPN: ``K`` components at every pixel."""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from spn_torch.layers.patch_product import PatchProductLayer
from spn_torch.semiring import Semiring


class PixelCategoricalLayer(nn.Module):
    """``components`` categorical leaves over ``levels`` values at each of ``height x width`` pixels.

    Parameters: ``logits`` ``(height, width, levels, components)``; the leaf distributions are
    ``log_softmax`` over the ``levels`` axis (:meth:`log_probs`). The levels axis comes before
    the components axis so that the table reshapes without a copy into the
    ``(height * width * levels, components)`` lookup matrix.

    Args:
        height, width: image size in pixels.
        levels: number of values of every pixel (>= 2).
        components: leaves per pixel, ``K`` (>= 1).
        logits: optional initial ``(height, width, levels, components)`` logits (default zeros:
            uniform leaves).
    """

    def __init__(self, height: int, width: int, levels: int, components: int, logits: Optional[Tensor] = None) -> None:
        super().__init__()
        assert height >= 1 and width >= 1 and levels >= 2 and components >= 1, (
            f"bad leaf layer size {height}x{width}, {levels} levels, {components} components"
        )
        self.height: int = int(height)
        self.width: int = int(width)
        self.levels: int = int(levels)
        self.components: int = int(components)
        shape = (self.height, self.width, self.levels, self.components)
        if logits is None:
            logits = torch.zeros(shape)
        assert tuple(logits.shape) == shape, f"leaf logits must be {shape}, got {tuple(logits.shape)}"
        self.logits = nn.Parameter(logits.clone())
        self.register_buffer("row_offset", torch.arange(self.height * self.width, dtype=torch.long) * self.levels)

    def log_probs(self) -> Tensor:
        """Normalized leaf log-probabilities ``(height, width, levels, components)``."""
        return torch.log_softmax(self.logits, dim=2)

    def forward(self, levels: Tensor, missing: Optional[Tensor], semiring: Semiring, log_probs: Tensor) -> Tensor:
        """Leaf log-values ``(batch, height, width, components)``.

        Args:
            levels: int64 ``(batch, height, width)`` pixel values in ``0 .. levels - 1`` (any
                value where ``missing``).
            missing: bool ``(batch, height, width)`` marginalized pixels, or None (all observed).
                Their leaves give log 1 = 0, or in max-product the leaf's largest log-probability.
            semiring: ``Semiring.SUM_PRODUCT`` or ``Semiring.MAX_PRODUCT`` (:mod:`spn_torch.semiring`).
            log_probs: :meth:`log_probs` (passed in so callers can precompute or differentiate it).
        """
        batch = levels.shape[0]
        torch._assert(levels.dim() == 3 and levels.shape[1] == self.height and levels.shape[2] == self.width,
                      "leaf input must be (batch, height, width)")
        codes = levels if missing is None else torch.where(missing, torch.zeros_like(levels), levels)
        if self.levels == 2:  # affine in the level: no gather, and a backward without scatter
            low = log_probs[:, :, 0]
            vals = low + codes.unsqueeze(-1).to(log_probs.dtype) * (log_probs[:, :, 1] - low)
        else:
            table = log_probs.reshape(-1, self.components)
            vals = table.index_select(0, (codes.reshape(batch, -1) + self.row_offset).reshape(-1))
            vals = vals.view(batch, self.height, self.width, self.components)
        if missing is None:
            return vals
        if semiring == Semiring.MAX_PRODUCT:
            fill = log_probs.amax(dim=2).unsqueeze(0)
        else:
            fill = torch.zeros(1, 1, 1, 1, dtype=vals.dtype, device=vals.device)
        return torch.where(missing.unsqueeze(-1), fill, vals)

    def patch_values(self, levels: Tensor, missing: Optional[Tensor], semiring: Semiring, log_probs: Tensor,
                     product: PatchProductLayer, table: Optional[Tensor] = None,
                     rows: Optional[Tensor] = None) -> Tensor:
        """The leaves followed by the first patch product ``product``, fused:
        ``(batch, H, W) -> (batch, out_height, out_width, K)``, equal to
        ``product(self(levels, missing, semiring, log_probs))``.

        Level 0 of every pixel is the base: each patch adds its pixels' level-0 log-probabilities
        (a constant ``(patches, K)``) plus, through one batched matmul per patch, the change
        ``log p(v) - log p(0)`` of each pixel's actual value ``v`` (one-hot over the levels
        ``1 .. L-1`` and, when ``missing`` is given, the missing slot: 0 or in max-product the
        leaf's maximum). For binary pixels the one-hot is the pixel itself. The
        ``(batch, H, W, K)`` leaf tensor is never built (several times less memory traffic).
        With a precomputed flat ``table`` (:meth:`patch_table` of ``semiring`` as ``(rows, K)``)
        and its ``rows`` (:meth:`patch_rows`), as a frozen network keeps them, the products are
        gathered from it instead: fewer operations for small batches.
        """
        batch = levels.shape[0]
        torch._assert(product.height == self.height and product.width == self.width
                      and product.channels == self.components, "the product does not read these leaves")
        codes = levels if missing is None else torch.where(missing, torch.full_like(levels, self.levels), levels)
        if table is not None and rows is not None:  # row (patch, offset, slot) of the table; padding rows are 0
            per_patch = _patches(codes.unsqueeze(-1), product).reshape(batch, -1)
            picked = table.index_select(0, (per_patch + rows).reshape(-1))
            out = picked.view(batch, product.out_height * product.out_width, product.patch_h * product.patch_w, -1).sum(2)
            return out.reshape(batch, product.out_height, product.out_width, self.components)
        full = self.patch_table(log_probs, semiring, product)  # (patches, P, levels + 1, K)
        base = full[:, :, 0]
        slots = self.levels if missing is not None else self.levels - 1
        deltas = (full[:, :, 1 : 1 + slots] - base.unsqueeze(2)).reshape(full.shape[0], -1, self.components)
        if slots == 1 and missing is None:
            feats = codes.unsqueeze(-1).to(log_probs.dtype)
        else:
            feats = torch.nn.functional.one_hot(codes, self.levels + 1)[..., 1 : 1 + slots].to(log_probs.dtype)
        feats = _patches(feats, product).reshape(batch, full.shape[0], -1)
        out = torch.einsum("bnq,nqk->bnk", feats, deltas) + base.sum(1)
        return out.reshape(batch, product.out_height, product.out_width, self.components)

    def patch_rows(self, product: PatchProductLayer) -> Tensor:
        """``(num_patches * patch_h * patch_w,)`` first row of each (patch, offset) in the flat table."""
        n = product.out_height * product.out_width * product.patch_h * product.patch_w
        return torch.arange(n, device=self.row_offset.device) * (self.levels + 1)

    def patch_table(self, log_probs: Tensor, semiring: Semiring, product: PatchProductLayer) -> Tensor:
        """``(num_patches, patch_h * patch_w, levels + 1, K)``: every pixel's table plus its
        missing slot (0, or the maximum in max-product), channels permuted like ``product``,
        all-zero rows for padding pixels."""
        if semiring == Semiring.MAX_PRODUCT:
            miss = log_probs.amax(dim=2, keepdim=True)
        else:
            miss = torch.zeros(self.height, self.width, 1, self.components, dtype=log_probs.dtype, device=log_probs.device)
        table = torch.cat([log_probs, miss], 2)  # (H, W, levels + 1, K)
        if product.permuted:
            rows = torch.arange(self.height, device=table.device) % product.patch_h
            cols = torch.arange(self.width, device=table.device) % product.patch_w
            perm = product.permutation[rows][:, cols]  # (H, W, K)
            table = table.gather(3, perm.unsqueeze(2).expand(-1, -1, self.levels + 1, -1))
        table = _patches(table.unsqueeze(0), product)[0]
        return table.reshape(product.out_height * product.out_width, product.patch_h * product.patch_w,
                             self.levels + 1, self.components)


def _patches(x: Tensor, product: PatchProductLayer) -> Tensor:
    """``(batch, H, W, *rest) -> (batch, out_h, out_w, patch_h, patch_w, *rest)``, zero-padded."""
    batch = x.shape[0]
    rest = x.shape[3:]
    flat = x.reshape(batch, product.height, product.width, -1)
    if product.pad_h > 0 or product.pad_w > 0:
        flat = torch.nn.functional.pad(flat, (0, 0, 0, product.pad_w, 0, product.pad_h))
    flat = flat.reshape(batch, product.out_height, product.patch_h, product.out_width, product.patch_w, flat.shape[-1])
    flat = flat.permute(0, 1, 3, 2, 4, 5)
    return flat.reshape([batch, product.out_height, product.out_width, product.patch_h, product.patch_w] + list(rest))
