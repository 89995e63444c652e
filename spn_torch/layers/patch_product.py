"""Products over non-overlapping image patches: the decomposable merge of a tensorized SPN."""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn


class PatchProductLayer(nn.Module):
    """Product nodes over ``patch_h x patch_w`` patches of a ``(height, width)`` grid of regions.

    Product ``k`` of an output region multiplies (adds in log space) channel ``perm[a, b, k]`` of
    the input region at offset ``(a, b)`` of the patch; without a permutation the channels are
    aligned (``perm[a, b, k] = k``). The children of one product have disjoint scopes, so the
    products are decomposable; every output channel of a region has the same scope, so the sums
    above stay complete.

    A grid the patch does not tile is padded at the bottom/right with regions of value log 1:
    they stand for no pixel (a product over the real children only), which keeps the layer a
    valid SPN layer; ``padding=False`` makes such a grid an assertion error (the config
    validation names it first, see :mod:`spn_torch.tensorized.config`).

    Args:
        height, width: input grid (regions).
        channels: channels per region (unchanged by the layer).
        patch_h, patch_w: patch size.
        permutation: optional int64 ``(patch_h, patch_w, channels)``, each row a permutation.
        padding: allow padding.
    """

    def __init__(self, height: int, width: int, channels: int, patch_h: int, patch_w: int,
                 permutation: Optional[Tensor] = None, padding: bool = True) -> None:
        super().__init__()
        assert 1 <= patch_h <= height and 1 <= patch_w <= width, (
            f"patch {patch_h}x{patch_w} does not fit the {height}x{width} grid"
        )
        assert padding or (height % patch_h == 0 and width % patch_w == 0), (
            f"patch {patch_h}x{patch_w} does not tile the {height}x{width} grid"
        )
        self.height: int = int(height)
        self.width: int = int(width)
        self.channels: int = int(channels)
        self.patch_h: int = int(patch_h)
        self.patch_w: int = int(patch_w)
        self.out_height: int = -(-self.height // self.patch_h)
        self.out_width: int = -(-self.width // self.patch_w)
        self.pad_h: int = self.out_height * self.patch_h - self.height
        self.pad_w: int = self.out_width * self.patch_w - self.width
        self.permuted: bool = permutation is not None
        if permutation is None:
            permutation = torch.arange(self.channels).expand(self.patch_h, self.patch_w, self.channels)
        perm = permutation.long().clone()
        assert tuple(perm.shape) == (self.patch_h, self.patch_w, self.channels), "permutation must be (patch_h, patch_w, channels)"
        assert bool((perm.sort(dim=-1).values == torch.arange(self.channels)).all()), "every permutation row must permute 0..channels-1"
        self.register_buffer("permutation", perm)

    def forward(self, x: Tensor) -> Tensor:
        """``(batch, height, width, channels) -> (batch, out_height, out_width, channels)``, in either semiring."""
        torch._assert(x.dim() == 4 and x.shape[1] == self.height and x.shape[2] == self.width
                      and x.shape[3] == self.channels, "patch product input has the wrong shape")
        batch = x.shape[0]
        if self.pad_h > 0 or self.pad_w > 0:
            x = torch.nn.functional.pad(x, (0, 0, 0, self.pad_w, 0, self.pad_h))
        x = x.reshape(batch, self.out_height, self.patch_h, self.out_width, self.patch_w, self.channels)
        if self.permuted:
            index = self.permutation.view(1, 1, self.patch_h, 1, self.patch_w, self.channels)
            x = x.gather(5, index.expand(batch, self.out_height, self.patch_h, self.out_width, self.patch_w, self.channels))
        return x.sum(dim=4).sum(dim=2)  # two single-axis sums: several times faster than sum(dim=(2, 4))

    def backtrack(self, chosen: Tensor) -> Tensor:
        """Top-down: the active output channel ``(batch, out_height, out_width)`` int64 ->
        the active input channel of every input region ``(batch, height, width)``."""
        batch = chosen.shape[0]
        c = chosen.view(batch, self.out_height, 1, self.out_width, 1)
        c = c.expand(batch, self.out_height, self.patch_h, self.out_width, self.patch_w)
        if self.permuted:
            table = self.permutation.view(1, 1, self.patch_h, 1, self.patch_w, self.channels).expand(
                batch, self.out_height, self.patch_h, self.out_width, self.patch_w, self.channels)
            c = table.gather(5, c.unsqueeze(-1)).squeeze(-1)
        c = c.reshape(batch, self.out_height * self.patch_h, self.out_width * self.patch_w)
        return c[:, : self.height, : self.width]
